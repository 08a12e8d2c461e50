from pathlib import Path

import pytest

from schemas.config import Settings, load_config
from schemas.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]


def test_example_config_loads() -> None:
    settings = load_config(Settings, REPO / "ops" / "collector.example.toml", environ={})
    assert settings.collector.target_pairs == 4500
    assert settings.rig.arm.type == "sim"


def test_quality_run_configs_load() -> None:
    """ops/quality/cpu.toml is the quality checkpoint's collection and base recipe (its own
    training the earlier quality checkpoint BENCHMARKS.md reports); tiny96.toml is v0001's
    networks."""
    settings = load_config(Settings, REPO / "ops" / "quality" / "cpu.toml", environ={})
    training = settings.training
    assert (training.encoder.backbone, training.encoder.input_size) == ("resnet10_narrow", 96)
    assert training.encoder.tactile_contact_gain == 2.0
    assert (training.rotation.kind, training.rotation.bins) == ("turn_scan", 18)
    assert settings.collector.target_pairs == 27000 and settings.collector.auto_reset
    rates = settings.rig.sim.scene.object_rates
    assert rates is not None and max(rates, key=lambda kind: rates[kind]) == "garment"
    assert rates["knotted_thread"] > rates["thread"]  # knots for Table I: one a thread is few
    training = load_config(Settings, REPO / "ops" / "quality" / "tiny96.toml", environ={}).training
    assert (training.encoder.backbone, training.encoder.input_size) == ("tiny", 96)
    assert training.optim.epochs == 80 and training.rotation.optim.batch_size == 32
    assert training.rotation.kind == "stacked"


def test_the_two_stage_configs_continue_one_another() -> None:
    """ops/quality/two_stage_1.toml then two_stage_2.toml --from it: the same encoders (or the
    second refuses to start), the within-modality terms in both, neighbours and no rotation
    network in the first, plain batches and the rotation network in the second."""
    first, second = (
        load_config(Settings, REPO / "ops" / "quality" / f"two_stage_{n}.toml", environ={}).training
        for n in (1, 2)
    )
    assert first.encoder == second.encoder
    assert not first.rotation.enabled and second.rotation.enabled
    for stage in (first, second):
        assert stage.loss.tactile_self_weight > 0 and stage.loss.vision_self_weight > 0
    assert first.optim.same_round_neighbours > 0 and second.optim.same_round_share == 0
    # both lie over the quality recipe: its networks, optimiser and collection unless they say
    recipe = load_config(Settings, REPO / "ops" / "quality" / "cpu.toml", environ={})
    stage_one = load_config(Settings, REPO / "ops" / "quality" / "two_stage_1.toml", environ={})
    assert first.encoder == recipe.training.encoder
    assert second.rotation == recipe.training.rotation
    assert (first.optim.epochs, second.optim.epochs) == (4, 8)
    assert stage_one.collector == recipe.collector and stage_one.rig == recipe.rig


def test_the_blur_gap_config_changes_only_the_encoders_training() -> None:
    """ops/quality/blur_gap.toml, the previous quality checkpoint (BENCHMARKS.md "The previous
    quality checkpoint: blur_gap.toml remade from nothing"): cpu.toml's collection, networks,
    optimiser and rotation network, with a 32-d latent, blurred views, margin-weighted relief
    pastes and the local gap term over them."""
    recipe = load_config(Settings, REPO / "ops" / "quality" / "cpu.toml", environ={})
    blur_gap = load_config(Settings, REPO / "ops" / "quality" / "blur_gap.toml", environ={})
    assert blur_gap.collector == recipe.collector and blur_gap.rig == recipe.rig
    ours, theirs = blur_gap.training, recipe.training
    assert (ours.optim, ours.rotation, ours.run) == (theirs.optim, theirs.rotation, theirs.run)
    assert ours.encoder == theirs.encoder.model_copy(update={"embed_dim": 32})
    assert ours.augment.blur_share == 0.5 and ours.augment.blur_sigma_mm == (0.25, 1.0)
    assert (ours.loss.paste_share, ours.loss.paste_margin) == (0.5, 0.5)
    assert (ours.loss.local_gap_weight, ours.loss.local_gap_neighbours) == (1.0, 8)


def test_the_paste_margin_config_changes_only_the_pasted_pairs_margin() -> None:
    """ops/quality/paste_margin1.toml, the quality checkpoint (BENCHMARKS.md "The quality
    checkpoint: paste_margin1.toml remade from nothing"): blur_gap.toml with the pasted pairs'
    margin at the most the config allows, and nothing else changed."""
    blur_gap = load_config(Settings, REPO / "ops" / "quality" / "blur_gap.toml", environ={})
    margin = load_config(Settings, REPO / "ops" / "quality" / "paste_margin1.toml", environ={})
    assert margin.training.loss.paste_margin == 1.0
    changed = margin.model_copy(
        update={
            "training": margin.training.model_copy(
                update={"loss": margin.training.loss.model_copy(update={"paste_margin": 0.5})}
            )
        }
    )
    assert changed == blur_gap


def test_a_file_extends_another_table_by_table(tmp_path: Path) -> None:
    """``extends``: the base's settings first, the file's over them key by key (arrays and
    values replaced, tables merged), through a chain of bases, under the environment and flags."""
    (tmp_path / "root.toml").write_text(
        "[collector]\ntarget_pairs = 10\nseed = 3\n[collector.grid]\nregion = [0, 0.2, 0, 0.2]\n"
        "[rig.stamp]\nforce_n = 15.0\n"
    )
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mid.toml").write_text(
        'extends = "../root.toml"\n'
        "[collector]\nseed = 4\n[collector.grid]\nregion = [0, 0.1, 0, 0.1]\n"
    )
    path = tmp_path / "sub" / "top.toml"
    path.write_text('extends = "mid.toml"\n[collector]\ntarget_pairs = 20\n')
    env = {"SSVTP_RIG__STAMP__FORCE_N": "25"}
    settings = load_config(Settings, path, overrides={"collector": {"seed": 9}}, environ=env)
    assert settings.collector.target_pairs == 20  # the file over its bases
    assert settings.collector.grid.region == (0.0, 0.1, 0.0, 0.1)  # the nearer base's array
    assert settings.collector.seed == 9  # flags over everything
    assert settings.rig.stamp.force_n == 25.0  # the environment over the root's value
    assert load_config(Settings, path, environ={}).collector.seed == 4
    assert load_config(Settings, path, environ={}).rig.stamp.force_n == 15.0


@pytest.mark.parametrize(
    ("files", "expected"),
    [
        (
            {"c.toml": 'extends = "c.toml"\n'},
            r"extend one another in a loop: .*c\.toml -> .*c\.toml",
        ),
        (
            {"c.toml": 'extends = "b.toml"\n', "b.toml": 'extends = "c.toml"\n'},
            r"in a loop: .*c\.toml -> .*b\.toml -> .*c\.toml",
        ),
        (
            {"c.toml": 'extends = "base.toml"\n'},
            r"c\.toml extends 'base\.toml', but .*base\.toml does not exist",
        ),
        ({"c.toml": "extends = 3\n"}, r"extends must name a TOML file, got 3"),
        (
            {"c.toml": 'extends = "b.toml"\n', "b.toml": "[collector\n"},
            r"b\.toml is not valid TOML",
        ),
        (
            {"c.toml": 'extends = "b.toml"\n', "b.toml": "[collector]\nseed = 1.5\n"},
            r"collector\.seed: Input should be a valid integer",
        ),
    ],
)
def test_a_bad_base_file_is_a_clear_error(
    tmp_path: Path, files: dict[str, str], expected: str
) -> None:
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    with pytest.raises(ConfigError, match=expected) as raised:
        load_config(Settings, tmp_path / "c.toml", environ={})
    assert "\n" not in str(raised.value)


def test_precedence_defaults_file_env_flags(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text("[collector]\ntarget_pairs = 10\nseed = 3\n")
    env = {"SSVTP_COLLECTOR__TARGET_PAIRS": "20", "SSVTP_RIG__STAMP__FORCE_N": "25.5"}
    settings = load_config(Settings, path, overrides={"collector": {"seed": 9}}, environ=env)
    assert settings.collector.target_pairs == 20
    assert settings.collector.seed == 9
    assert settings.rig.stamp.force_n == 25.5


def test_backend_chosen_by_name_from_config(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[rig.arm]\ntype = "ur5"\nhost = "10.0.0.2"\n')
    settings = load_config(Settings, path, environ={})
    assert settings.rig.arm.type == "ur5"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[rig.stamp]\nforce_n = -1\n", r"rig\.stamp\.force_n: Input should be greater than 0"),
        ("[collector]\ntarget = 5\n", r"collector\.target is not a known setting"),
        ('[rig.arm]\ntype = "ur5"\n', r"rig\.arm\.ur5\.host is required"),
        ('[rig.arm]\ntype = "kuka"\n', r"rig\.arm"),
        ("[collector\n", r"not valid TOML"),
        (
            '[collector]\nauto_reset = "yes"\n',
            r"collector\.auto_reset: Input should be a valid bool",
        ),
        ('[rig.stamp]\nforce_n = "20"\n', r"rig\.stamp\.force_n: Input should be a valid number"),
        ("[collector]\nseed = 1.5\n", r"collector\.seed: Input should be a valid integer"),
        ("[rig.mount]\ndx = 0.0\ndz2 = 1\n", r"rig\.mount\.dz2 is not a known setting"),
        ("collector = 5\n", r"collector must be a table of settings \(\[collector\]\), not 5"),
        (
            "[training.augment]\nvision_offset_mm = 6.0\n",
            r"training\.augment\.vision_offset_mm: Input should be less than or equal to 4\.6",
        ),
        (
            "[training.augment]\nblur_sigma_mm = [1.0, 3.0]\n",
            r"training\.augment\.blur_sigma_mm: .*must be \[low, high\] with 0 < low <= high <= 2",
        ),
        (
            "[training.augment]\nvision_self_crop = [0.8, 0.5]\n",
            r"training\.augment\.vision_self_crop: .*must be \[low, high\] with "
            r"0\.1 <= low <= high <= 1, not \[0\.8, 0\.5\]",
        ),
        (
            "[training.loss]\npaste_share = 0.25\ntactile_self_weight = 1.0\n",
            r"training\.loss: .*paste_share cannot be combined with tactile_self_weight",
        ),
        (
            '[training.loss]\npaste_share = 0.25\npaste_donors = "strongest"\n',
            r"training\.loss: .*paste_donors = 'strongest' .* needs paste_from = 'salient'",
        ),
        (
            "[training.loss]\npaste_margin = 0.2\n",
            r"training\.loss: .*paste_margin acts on the pasted pairs' hard negatives: set "
            "paste_share too",
        ),
        (
            "[training.loss]\npaste_tactile_weight = 1.0\n",
            r"training\.loss: .*paste_tactile_weight acts on the pasted pairs' tactile views: "
            "set paste_share too",
        ),
        (
            "[training.loss]\npaste_share = 0.5\npaste_margin = 1.5\n",
            r"training\.loss\.paste_margin: Input should be less than or equal to 1",
        ),
        (
            "[training.loss]\ngap_weight = -1.0\n",
            r"training\.loss\.gap_weight: Input should be greater than or equal to 0",
        ),
        (
            "[training.loss]\nlocal_gap_weight = 1.0\nlocal_gap_neighbours = 1\n",
            r"training\.loss\.local_gap_neighbours: Input should be greater than or equal to 2",
        ),
    ],
)
def test_bad_values_read_like_sentences(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=expected) as raised:
        # the flags of `ssvtp collect` always add (possibly empty) sections on top
        load_config(Settings, path, overrides={"collector": {}, "rig": {}}, environ={})
    assert "\n" not in str(raised.value)  # one line


def test_strict_values_still_take_toml_arrays_and_paths(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_text('[collector]\ndata_dir = "d"\n[collector.grid]\nregion = [0, 0.2, 0, 0.2]\n')
    env = {"SSVTP_COLLECTOR__AUTO_RESET": "true", "SSVTP_RIG__STAMP__FORCE_N": "25"}
    settings = load_config(Settings, path, environ=env)
    assert settings.collector.grid.region == (0.0, 0.2, 0.0, 0.2)
    assert settings.collector.data_dir == Path("d") and settings.collector.auto_reset is True
    assert settings.rig.stamp.force_n == 25.0


def test_a_config_file_that_is_not_utf8_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / "c.toml"
    path.write_bytes(b"[collector]\nseed = 3 # caf\xe9\n")
    with pytest.raises(ConfigError, match=r"not UTF-8 text .* byte 0xe9"):
        load_config(Settings, path, environ={})


def test_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(Settings, tmp_path / "nope.toml", environ={})


@pytest.mark.parametrize(
    ("enabled", "epochs", "from_parent", "publishes", "reads_start"),
    [
        (True, 2, False, True, True),  # trained from its configured start
        (True, 2, True, True, False),  # trained on from the parent's network
        (True, 0, True, True, False),  # the parent's network kept as it was
        (True, 0, False, False, False),  # nothing trained, no parent: no random start published
        (False, 2, True, False, False),
    ],
)
def test_when_a_run_publishes_and_starts_a_rotation_network(
    enabled: bool, epochs: int, from_parent: bool, publishes: bool, reads_start: bool
) -> None:
    from schemas.training import RotationConfig, RotationOptimConfig

    rotation = RotationConfig(enabled=enabled, optim=RotationOptimConfig(epochs=epochs))
    assert rotation.publishes_network(from_parent) is publishes
    assert rotation.reads_start_weights(from_parent) is reads_start


def test_partial_rotation_optim_table_keeps_the_rotation_batch(tmp_path: Path) -> None:
    from schemas.training import TrainingConfig

    path = tmp_path / "t.toml"
    path.write_text("[rotation.optim]\nepochs = 20\n")
    config = load_config(TrainingConfig, path, environ={})
    assert config.rotation.optim.epochs == 20
    assert config.rotation.optim.batch_size == 32  # the rotation default, not the encoders' 512
    assert config.optim.batch_size == 512
