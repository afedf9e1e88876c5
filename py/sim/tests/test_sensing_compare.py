"""``obsim compare-sensing``: the paired comparison of a sensing-on and a sensing-off closed loop
on the same scenes (docs/sensing.md, "Sensing on and off in the closed loop"), on hand-built
results whose every number is known."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from obsim.cli import main
from obsim.sensing_compare import CompareError, compare


def _scene(i: int, verdicts: list[str], success: bool | None) -> dict[str, object]:
    return {
        "scene_id": i,
        "object_id": i % 3,
        "verdicts": verdicts,
        "verdict": verdicts[-1],
        "success": success,
    }


def _write(path: Path, scenes: list[dict[str, object]]) -> Path:
    path.write_text(json.dumps({"summary": {}, "scenes": scenes}))
    return path


def _pair(tmp_path: Path) -> tuple[Path, Path]:
    on = [
        _scene(0, ["sense", "act"], True),  # acts only with sensing, succeeds
        _scene(1, ["sense", "act"], False),  # acts only with sensing, fails
        _scene(2, ["sense", "abstain"], None),  # abstains in both
        _scene(3, ["act"], True),  # no sense, acts in both
        _scene(4, ["abstain"], None),  # no sense, but the off run acted (alpha_t differs)
        _scene(5, ["sense", "act"], True),  # acts in both
    ]
    off = [
        _scene(0, ["abstain"], None),
        _scene(1, ["abstain"], None),
        _scene(2, ["abstain"], None),
        _scene(3, ["act"], True),
        _scene(4, ["act"], False),
        _scene(5, ["act"], True),
    ]
    return _write(tmp_path / "on.json", on), _write(tmp_path / "off.json", off)


def test_paired_counts_and_differences(tmp_path: Path) -> None:
    on, off = _pair(tmp_path)
    res = compare(on, off, bootstrap=200)
    assert res["sensing_on"]["act_rate"] == pytest.approx(4 / 6)
    assert res["sensing_on"]["success_when_acting"] == pytest.approx(3 / 4)
    assert res["sensing_off"]["act_rate"] == pytest.approx(3 / 6)
    assert res["sensing_off"]["success_when_acting"] == pytest.approx(2 / 3)
    d = res["difference_on_minus_off"]
    assert d["act_rate"]["value"] == pytest.approx(1 / 6)
    assert d["success_when_acting"]["value"] == pytest.approx(3 / 4 - 2 / 3)
    assert d["successes_per_scene"]["value"] == pytest.approx(1 / 6)
    lo, hi = d["act_rate"]["ci95"]
    assert lo <= 1 / 6 <= hi
    ss = res["sensed_scenes"]
    assert (ss["n"], ss["act_in_both"], ss["abstain_in_both"]) == (4, 1, 1)
    assert (ss["act_only_with_sensing"], ss["act_only_without_sensing"]) == (2, 0)
    assert ss["success_of_act_only_with_sensing"] == pytest.approx(0.5)
    assert res["unsensed_scenes_with_different_verdicts"] == 1
    # the bootstrap is seeded: the same intervals again
    assert compare(on, off, bootstrap=200)["difference_on_minus_off"] == d


def test_different_scenes_or_a_sensing_off_run_that_sensed_are_refused(tmp_path: Path) -> None:
    on, off = _pair(tmp_path)
    other = json.loads(off.read_text())
    other["scenes"][2]["scene_id"] = 9
    with pytest.raises(CompareError, match="scene 2: .* not the same scenes"):
        compare(on, _write(tmp_path / "other.json", other["scenes"]))
    with pytest.raises(CompareError, match="expected a sensing-off run"):
        compare(on, on)
    with pytest.raises(CompareError, match="6 scenes"):
        compare(on, _write(tmp_path / "short.json", other["scenes"][:5]))
    (tmp_path / "bad.json").write_text("{")
    assert main(["compare-sensing", str(on), str(tmp_path / "bad.json")]) == 2


def test_cli_prints_and_writes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    on, off = _pair(tmp_path)
    assert main(["compare-sensing", str(on), str(off), "--out", str(tmp_path / "c.json")]) == 0
    printed = capsys.readouterr().out
    assert "sensing on vs off: 6 scenes, 4 sensed" in printed and "act only with sensing 2" in printed
    assert json.loads((tmp_path / "c.json").read_text())["scenes"] == 6
