"""Bad input gives clear errors: unknown corpus, missing assets, invalid configuration."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from obsim.cli import main
from obsim.config import ConfigError, load_config, repository_root
from obsim.objects import AssetError, CorpusError, libero_corpus, load_corpus

TINY = repository_root() / "configs" / "sim" / "tiny.toml"


def _write(tmp_path: Path, old: str, new: str) -> Path:
    text = TINY.read_text()
    assert old in text
    p = tmp_path / "cfg.toml"
    p.write_text(text.replace(old, new, 1))
    return p


def test_unknown_corpus() -> None:
    with pytest.raises(CorpusError, match="unknown corpus 'ycb'"):
        load_corpus("ycb")
    with pytest.raises(CorpusError, match="needs a folder"):
        load_corpus("libero:")


def test_unknown_top_level_key(tmp_path: Path) -> None:
    p = _write(tmp_path, "[dataset]", "colour = 3\n[dataset]")
    with pytest.raises(ConfigError, match=r"cfg\.toml: unknown key 'colour'"):
        load_config(p)


def test_unknown_section_key_names_file_and_key(tmp_path: Path) -> None:
    p = _write(tmp_path, "[rollout]", "[rollout]\nhold_step = 400")
    with pytest.raises(ConfigError, match=r"cfg\.toml: unknown key 'rollout\.hold_step'"):
        load_config(p)


def test_unknown_fold(tmp_path: Path) -> None:
    p = _write(tmp_path, "test = 3 }", "test = 3, holdout = 2 }")
    with pytest.raises(ConfigError, match=r"unknown key 'dataset\.folds\.holdout'"):
        load_config(p)


@pytest.mark.parametrize(
    ("old", "new", "key"),
    [
        ("candidates = 4", "candidates = 40", "proposal.candidates"),
        ("candidates = 4", "candidates = 4.5", "proposal.candidates"),
        ("timestep_s = 0.002", "timestep_s = -0.002", "rollout.timestep_s"),
        ("shard_size = 4", "shard_size = 0", "dataset.shard_size"),
        ('object_sampling = "cycle"', 'object_sampling = "random"', "dataset.object_sampling"),
        ("rho_mix = 0.5", 'rho_mix = "half"', "proposal.rho_mix"),
        ("rho_mix = 0.5", "rho_mix = 0.0", "proposal.rho_mix"),
        ("com_fraction = 0.45", "com_fraction = 1.5", "scene.com_fraction"),
        ("clearance_max_m = 0.03", "clearance_max_m = 0.001", "proposal.clearance_max_m"),
        ("success_height_m = 0.05", "success_height_m = 0.5", "rollout.success_height_m"),
        ("metal = 0.2", "metal = 0.0", "scene.material_friction.metal"),
        ("metal = 0.2", 'metal = "low"', "scene.material_friction.metal"),
    ],
)
def test_invalid_values(tmp_path: Path, old: str, new: str, key: str) -> None:
    p = _write(tmp_path, old, new)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_config(p)


def test_material_friction_table_is_exact(tmp_path: Path) -> None:
    """Every contact material needs a friction median, and a misspelt one is refused by name."""
    p = _write(tmp_path, "metal = 0.2", "metals = 0.2")
    with pytest.raises(ConfigError, match=r"unknown key 'scene\.material_friction\.metals'"):
        load_config(p)
    p = _write(tmp_path, ", metal = 0.2", "")
    with pytest.raises(ConfigError, match=r"missing key 'scene\.material_friction\.metal'"):
        load_config(p)


def test_missing_key(tmp_path: Path) -> None:
    p = _write(tmp_path, "hold_steps = 400\n", "")
    with pytest.raises(ConfigError, match=r"missing key 'rollout\.hold_steps'"):
        load_config(p)


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


def test_missing_libero_folder(tmp_path: Path) -> None:
    with pytest.raises(AssetError, match="LIBERO asset folder not found"):
        libero_corpus(tmp_path / "absent")


def test_missing_and_corrupt_asset_files(tmp_path: Path, libero_dir: Path) -> None:
    copy = tmp_path / "libero"
    shutil.copytree(libero_dir / "butter", copy / "butter")
    for f in (copy / "butter").rglob("*"):
        f.chmod(0o644 if f.is_file() else 0o755)
    (copy / "butter").chmod(0o755)
    assert len(libero_corpus(copy)) == 1
    msh = copy / "butter" / "visual" / "butter_vis.msh"
    msh.write_bytes(msh.read_bytes()[:100])
    with pytest.raises(AssetError, match=r"butter_vis\.msh: malformed"):
        libero_corpus(copy)
    msh.unlink()
    with pytest.raises(AssetError, match=r"missing asset file: .*butter_vis\.msh"):
        libero_corpus(copy)
    (copy / "butter" / "butter.xml").write_text("<mujoco><worldbody>")
    with pytest.raises(AssetError, match="unreadable XML"):
        libero_corpus(copy)


def test_cli_reports_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(
        ["generate", "--corpus", "nope", "--config", str(TINY), "--out", str(tmp_path / "o"), "--quiet"]
    )
    assert rc == 2
    assert "unknown corpus 'nope'" in capsys.readouterr().err
    rc = main(
        ["generate", "--corpus", f"libero:{tmp_path / 'x'}", "--config", str(TINY), "--out", str(tmp_path)]
    )
    assert rc == 2
    assert "LIBERO asset folder not found" in capsys.readouterr().err
    p = _write(tmp_path, "[camera]", "[camera]\nexposure = 1")
    rc = main(["generate", "--config", str(p), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "unknown key 'camera.exposure'" in capsys.readouterr().err
    rc = main(["generate", "--config", str(TINY), "--out", str(tmp_path / "o"), "--shard", "3/2"])
    assert rc == 2
    assert "--shard 3/2" in capsys.readouterr().err


def test_gripper_file_read_by_the_crate_parser(tmp_path: Path) -> None:
    # One parser of configs/gripper.toml (the wrench crate's, through the bindings): the simulator's
    # geometry is the crate's, and a bad file is refused naming the file and the field.
    from obsim.config import load_gripper_geometry

    good = repository_root() / "configs" / "gripper.toml"
    geo = load_gripper_geometry(good)
    assert (geo.max_opening_m, geo.jaw_depth_m, geo.max_grip_force_n) == (0.08, 0.045, 20.0)
    text = good.read_text()
    for old, new, field in (
        ("jaw_depth_m = 0.045", "jaw_depth_m = -1", "gripper.jaw_depth_m"),
        ("pad_half_width_m = 0.011\n", "", "gripper.pad_half_width_m"),
        ("jaw_depth_m = 0.045", "jaw_depth_m = 0.045\njaw_dept_m = 0.05", "gripper.jaw_dept_m"),
    ):
        bad = tmp_path / "gripper.toml"
        bad.write_text(text.replace(old, new))
        with pytest.raises(ConfigError, match=rf"gripper.toml.*{field}"):
            load_gripper_geometry(bad)
