"""The decision node's MCAP log against its JSON Schemas (issue 17).

Every record of every channel of the committed golden log
(tests/fixtures/golden-log/golden.mcap) must validate against (a) the schema
the log embeds for its channel and (b) the committed schema file
crates/decision-node/schemas/<name>.json, which the node derives from its
record types (`decision-node schemas --check` keeps the files current).
A deliberately broken record must fail, so the validation can fail.
"""

from __future__ import annotations

import copy
import json
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from jsonschema import Draft202012Validator
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parent.parent
GOLDEN_LOGS = sorted((ROOT / "tests" / "fixtures" / "golden-log").glob("*.mcap"))
SCHEMA_DIR = ROOT / "crates" / "decision-node" / "schemas"

# Channels the golden log's scripted closed loop exercises (`/ob/delivery` is
# written by the iceoryx2 serving loop only, so the golden log has none).
EXPECTED_TOPICS = {
    "/ob/config",
    "/ob/latent",
    "/ob/decision",
    "/ob/feedback",
    "/ob/aci",
    "/ob/reject",
    "/ob/probe",
}
NON_FINITE = ("nan", "inf", "-inf")


class Channel:
    """One channel of a log: its schema name, embedded schema and records."""

    def __init__(self, topic: str, schema_name: str, encoding: str, schema: dict[str, Any]) -> None:
        self.topic = topic
        self.schema_name = schema_name
        self.encoding = encoding
        self.embedded = schema
        self.records: list[Any] = []


def read_log(path: Path) -> dict[str, Channel]:
    channels: dict[str, Channel] = {}
    with path.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            ch = channels.get(channel.topic)
            if ch is None:
                assert schema is not None, f"{path.name}: {channel.topic} has no schema"
                assert channel.message_encoding == "json", channel
                ch = Channel(channel.topic, schema.name, schema.encoding, json.loads(schema.data))
                channels[channel.topic] = ch
            ch.records.append(json.loads(message.data))
    return channels


@pytest.fixture(scope="module", params=GOLDEN_LOGS, ids=[p.name for p in GOLDEN_LOGS])
def log(request: pytest.FixtureRequest) -> dict[str, Channel]:
    path: Path = request.param
    return read_log(path)


def committed_schema(name: str) -> dict[str, Any]:
    path = SCHEMA_DIR / f"{name}.json"
    assert path.is_file(), f"no committed schema {path}"
    schema: dict[str, Any] = json.loads(path.read_text())
    return schema


def validator(schema: dict[str, Any]) -> Draft202012Validator:
    Draft202012Validator.check_schema(schema)
    return Draft202012Validator(schema)


def errors(v: Draft202012Validator, record: Any) -> list[str]:
    return [f"{'/'.join(map(str, e.absolute_path)) or '(root)'}: {e.message}" for e in v.iter_errors(record)]


def validate_all(log: dict[str, Channel], which: str) -> Counter[str]:
    counts: Counter[str] = Counter()
    for topic, ch in sorted(log.items()):
        schema = ch.embedded if which == "embedded" else committed_schema(ch.schema_name)
        v = validator(schema)
        for i, record in enumerate(ch.records):
            bad = errors(v, record)
            assert not bad, f"{topic} record {i} against the {which} {ch.schema_name}: {bad[:5]}"
            counts[topic] += 1
    return counts


def test_golden_log_exists() -> None:
    assert GOLDEN_LOGS, "tests/fixtures/golden-log/*.mcap is missing"


def test_channels_and_schema_names(log: dict[str, Channel]) -> None:
    assert EXPECTED_TOPICS <= set(log), sorted(log)
    for topic, ch in log.items():
        assert ch.encoding == "jsonschema", (topic, ch.encoding)
        assert ch.schema_name.startswith("ob.log.") and ch.schema_name.endswith(".v1"), ch.schema_name
        assert ch.records, topic
    assert len(log["/ob/config"].records) == 1


@pytest.mark.parametrize("which", ["embedded", "committed"])
def test_every_record_validates(log: dict[str, Channel], which: str) -> None:
    counts = validate_all(log, which)
    for topic in log:
        assert counts[topic] > 0, f"{topic}: no record validated"
    assert counts["/ob/decision"] >= 200, counts
    assert sum(counts.values()) == sum(len(ch.records) for ch in log.values())


def test_committed_schemas_cover_every_channel_and_allow_non_finite_floats() -> None:
    names = sorted(p.name for p in SCHEMA_DIR.glob("ob.log.*.v1.json"))
    assert len(names) == 8, names
    decision = committed_schema("ob.log.Decision.v1")
    assert decision["title"] == "ob.log.Decision.v1"
    for name in names:
        validator(committed_schema(name.removesuffix(".json")))
    # A float that may be non-finite accepts a number or exactly the three strings.
    s = decision["properties"]["s"]
    assert {"enum": list(NON_FINITE)} in s["oneOf"], s
    sv = Draft202012Validator(s)
    assert all(sv.is_valid(x) for x in [0.25, -1, 0, *NON_FINITE]), s
    assert not any(sv.is_valid(x) for x in ["0.25", "NaN", "Infinity", None, True]), s


def broken_variants(record: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    out = []
    for key, value in [
        ("s", "0.5"),  # a string where a number is required
        ("s", "NaN"),  # not one of the convention's three strings
        ("seq", -1),  # a u64
        ("verdict_name", "maybe"),
        ("payload", "00"),
        ("unexpected_key", 1),
    ]:
        r = copy.deepcopy(record)
        r[key] = value
        out.append((f"{key}={value!r}", r))
    r = copy.deepcopy(record)
    del r["q_hat"]
    out.append(("missing q_hat", r))
    r = copy.deepcopy(record)
    r["cand_s"] = [*r["cand_s"], None]
    out.append(("cand_s with null", r))
    return out


def test_a_broken_record_fails(log: dict[str, Channel]) -> None:
    decisions = log["/ob/decision"]
    record = decisions.records[0]
    committed = validator(committed_schema(decisions.schema_name))
    embedded = validator(decisions.embedded)
    assert not errors(committed, record) and not errors(embedded, record)
    for what, bad in broken_variants(record):
        assert errors(committed, bad), f"committed {decisions.schema_name} accepted {what}"
        if what != "unexpected_key=1":  # the hand-written v1 schemas allowed extra keys
            assert errors(embedded, bad), f"embedded {decisions.schema_name} accepted {what}"
    # The convention's spellings are valid wherever a float may be non-finite.
    for spelling in NON_FINITE:
        ok = copy.deepcopy(record)
        ok["s"] = spelling
        ok["q_hat"] = spelling
        assert not errors(committed, ok), spelling
    feedback = log["/ob/feedback"]
    fb = copy.deepcopy(feedback.records[0])
    fb["margin"] = "1.0"
    assert errors(validator(committed_schema(feedback.schema_name)), fb)
