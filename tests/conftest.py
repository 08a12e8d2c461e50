"""Fixtures shared across the packages' tests."""

from tests.s3_server import s3

__all__ = ["s3"]  # a loopback S3-compatible server (moto), for every package's tests
