"""core.provenance: the one record of where a result came from, shared by every stage."""

from __future__ import annotations

import json

from core.provenance import Provenance, hash_inputs, samm_version


def test_round_trip_through_json():
    p = Provenance(settings={"h_hinge": 0.25, "order": 2})
    q = Provenance.from_dict(json.loads(json.dumps(p.to_dict())))
    assert q == p
    assert p.version == samm_version() != ""
    assert p.created.endswith("Z")


def test_hash_inputs_ignores_key_order():
    assert hash_inputs({"a": 1, "b": [1, 2]}) == hash_inputs({"b": [1, 2], "a": 1})
    assert hash_inputs({"a": 1}) != hash_inputs({"a": 2})
    assert len(hash_inputs({})) == 16
