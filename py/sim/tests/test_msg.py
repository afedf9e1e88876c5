"""The ctypes twins of obsim.msg match the Rust message types: size,
alignment, field order, offsets, element types, and the iceoryx2 type name,
all compared with crates/decision-node/schemas/messages.layout.json (which a
Rust test checks against the Rust types with offset_of!)."""

from __future__ import annotations

import ctypes
import json
from pathlib import Path
from typing import Any

import pytest

from obsim import msg

LAYOUT = Path(__file__).resolve().parents[3] / "crates" / "decision-node" / "schemas" / "messages.layout.json"
CTYPE_NAMES = {
    ctypes.c_uint64: "u64",
    ctypes.c_uint32: "u32",
    ctypes.c_int32: "i32",
    ctypes.c_uint8: "u8",
    ctypes.c_float: "f32",
}


def _type_name(t: Any) -> str:
    if hasattr(t, "_length_"):
        inner = _type_name(t._type_)
        # Rust spells nested arrays outer-first: f32[32][7].
        base, _, dims = inner.partition("[")
        return f"{base}[{t._length_}]" + (f"[{dims}" if dims else "")
    return CTYPE_NAMES[t]


@pytest.mark.parametrize(
    ("cls", "name", "size"),
    [
        (msg.LatentMsg, "LatentMsg", 1448),
        (msg.DecisionMsg, "DecisionMsg", 96),
        (msg.FeedbackMsg, "FeedbackMsg", 40),
    ],
)
def test_ctypes_twin_matches_rust_layout(cls: Any, name: str, size: int) -> None:
    rust = json.loads(LAYOUT.read_text())[name]
    assert ctypes.sizeof(cls) == rust["size"] == size
    assert ctypes.alignment(cls) == rust["align"]
    assert cls.type_name() == rust["type_name"]
    ours = [(f[0], getattr(cls, f[0]).offset, _type_name(f[1])) for f in cls._fields_]
    theirs = [(f["name"], f["offset"], f["type"]) for f in rust["fields"]]
    assert ours == theirs


def test_iceoryx2_sees_the_versioned_type_names() -> None:
    from iceoryx2.type_name import get_type_name

    assert get_type_name(msg.LatentMsg) == "ob.LatentMsg.v1"
    assert get_type_name(msg.DecisionMsg) == "ob.DecisionMsg.v1"
    assert get_type_name(msg.FeedbackMsg) == "ob.FeedbackMsg.v1"


def test_builders_fill_the_used_entries() -> None:
    m = msg.latent(3, 4, [0.5] * 64, [-1.0] * 64, [[0.0, 0.0, 0.05, 0.0, 3.14, 0.0, 0.04]])
    assert (m.seq, m.scene_id, m.latent_dim, m.n_cand) == (3, 4, 64, 1)
    assert m.cand[0][6] == pytest.approx(0.04) and m.cand[1][6] == 0.0
    f = msg.feedback(3, 4, success=1, slip=0.25)
    assert bytes(f)[24] == 1 and bytes(f)[25:28] == b"\0\0\0"


def test_reject_codes_and_flags_match_rust() -> None:
    layout = json.loads(LAYOUT.read_text())
    assert msg.REJECT_CODES == layout["reject_codes"]
    assert layout["flags"] == {
        "LatentMsg": {"PRIOR_REENCODED": msg.PRIOR_REENCODED, "SENSE_RESPONSE": msg.SENSE_RESPONSE},
        "FeedbackMsg": {"PROBE": msg.PROBE},
    }
    assert (msg.REJECT_CODES["sense_unknown_scene"], msg.REJECT_CODES["viewpoint_out_of_range"]) == (8, 9)
    assert msg.REJECT_CODES["probe_without_decision"] == 108
