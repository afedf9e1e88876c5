"""The procedural corpus: 13 objects, 6 single boxes, distinct textures.

rho, nu and w are tested in test_corpus_protocol.py.
"""

from __future__ import annotations

from obsim.objects import procedural_corpus


def test_procedural_corpus_shape() -> None:
    specs = procedural_corpus()
    assert len(specs) == 13
    assert [s.single_box for s in specs] == [True] * 6 + [False] * 7
    assert len({s.name for s in specs}) == 13
    assert len({s.texture_png for s in specs}) == 13
    for s in specs[:6]:
        assert len(s.collision) == 1 and s.collision[0].kind == "box"
    for s in specs[6:]:
        assert any(g.kind != "box" for g in s.collision) or len(s.collision) > 1
    # every object fits the 80 mm opening across at least one horizontal axis
    for s in specs:
        assert 2 * min(s.half_extents()[:2]) < 0.08, s.name
