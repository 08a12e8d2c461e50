"""Datasets: the shard reader, torch datasets with the paper's augmentations, versions (manifests),
splits and statistics, public-layout export/import, releases and the download client.

Imports only :mod:`schemas` of ours (see DESIGN.md, "Layout and who may import whom").
"""
