"""The MCAP schemas are the writer's own definitions (flightlog.topics) and hold every message:
each record of a run validates against the schema its channel declares, read back with the mcap
reader and checked with jsonschema; the project's schemas are closed to undeclared fields."""

from __future__ import annotations

import json

import jsonschema
import pytest
from mcap.reader import make_reader

from flightlog import topics as T


def validate_run(run_dir) -> tuple[dict, dict]:
    """(messages per topic, {topic: the errors}) of run.mcap against its own schemas."""
    bad, counts, validators = {}, {}, {}
    with open(run_dir / "run.mcap", "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages():
            v = validators.get(schema.id)
            if v is None:
                doc = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(doc)
                v = validators[schema.id] = jsonschema.Draft202012Validator(doc)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            for err in v.iter_errors(json.loads(msg.data)):
                bad.setdefault(channel.topic, set()).add(f"{list(err.absolute_path)}: {err.message[:120]}")
    return counts, bad


@pytest.mark.parametrize("name", sorted(T.PROJECT_SCHEMAS) + sorted(T.FOXGLOVE_SCHEMAS))
def test_every_schema_is_a_valid_json_schema(name):
    doc = {**T.PROJECT_SCHEMAS, **T.FOXGLOVE_SCHEMAS}[name]
    jsonschema.Draft202012Validator.check_schema(doc)
    assert doc["title"] == name


@pytest.mark.parametrize("fixture", ["flight", "rig_move"])
def test_every_message_of_a_run_matches_its_channels_schema(fixture, request):
    run_dir = request.getfixturevalue(fixture)[0]
    counts, bad = validate_run(run_dir)
    assert counts and not bad, {k: sorted(v)[:3] for k, v in bad.items()}


def test_a_field_the_schema_does_not_declare_is_caught():
    """Closed schemas: what drifted before (a writer adding fields nobody declared) fails."""
    v = jsonschema.Draft202012Validator(T.PROJECT_SCHEMAS["landing.Controller"])
    ok = {"position_error_m": [0.0, 0.0, 0.0], "velocity_error_mps": [0.0, 0.0, 0.0]}
    assert not list(v.iter_errors(ok))
    assert list(v.iter_errors({**ok, "thrust_ff_n": 9.8}))
    assert list(v.iter_errors({**ok, "model_error_m": [None, None, None]}))
    assert not list(v.iter_errors({**ok, "model_error_m": None, "phase": "hover"}))


def _proto_fields(name: str) -> dict:
    """Field-name tree of Foxglove's published schema ``name``, from the protobuf descriptors the
    Foxglove SDK carries (google.protobuf.Timestamp is {sec, nsec} in Foxglove's JSON encoding)."""
    import warnings
    from google.protobuf import descriptor_pb2, descriptor_pool
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove.schemas as fs
    sch = getattr(fs, name.split(".", 1)[1]).get_schema()
    assert sch.encoding == "protobuf" and sch.name == name
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(sch.data).file:
        pool.Add(f)

    def walk(d):
        if d.full_name == "google.protobuf.Timestamp":
            return {"sec": None, "nsec": None}
        return {f.name: walk(f.message_type) if f.message_type is not None else None for f in d.fields}
    return walk(pool.FindMessageTypeByName(name))


def _json_fields(doc: dict) -> dict:
    props = doc.get("properties")
    return {k: _json_fields(v) if "properties" in v else None for k, v in props.items()} if props else None


@pytest.mark.parametrize("name", sorted(T.FOXGLOVE_SCHEMAS))
def test_foxglove_schemas_have_the_fields_of_foxgloves_published_ones(name):
    assert _json_fields(T.FOXGLOVE_SCHEMAS[name]) == _proto_fields(name)
