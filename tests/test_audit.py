import json

import pytest

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from ledger.audit import AuditRecord, build_log, verify
from hfgat.identity import public_bytes
from compliance.zk import prove_at_most
from conftest import run_hfgat


def make_log(signers=None):
    peers = [Ed25519PrivateKey.generate() for _ in range(5)]
    uav = Ed25519PrivateKey.generate()
    entries = []
    for k in range(5):
        event = f"reflexive|uav=3|t={10 + k}.0"
        proof, _ = prove_at_most("altitude_dm", 900 + k, 1500, 16, event.encode())
        entries.append((3, uav, event, proof.to_bytes()))
    return build_log(entries, peers, signers), [public_bytes(p) for p in peers]


def test_a_record_verifies_and_tampered_copies_do_not():
    recs, keys = make_log()
    assert all(verify(r, keys) == [] for r in recs)
    r = recs[2]
    d = json.loads(r.to_json())
    assert AuditRecord.from_json(r.to_json()) == r
    assert AuditRecord.from_bytes(r.to_bytes()) == r and len(r.to_bytes()) < 0.8 * len(r.to_json())
    with pytest.raises(ValueError, match="not an audit record"):
        AuditRecord.from_bytes(r.to_bytes()[:-5])
    tampered_event = AuditRecord.from_json(json.dumps({**d, "event": "reflexive|uav=3|t=99.0"}))
    assert "signature" in " ".join(verify(tampered_event, keys))
    other = recs[3]
    swapped = AuditRecord.from_json(json.dumps({**d, "path": json.loads(other.to_json())["path"]}))
    assert "not included" in " ".join(verify(swapped, keys))


def test_a_tree_head_signed_for_another_log_does_not_verify():
    recs, keys = make_log()
    d = json.loads(recs[0].to_json())
    other_log = AuditRecord.from_json(json.dumps({**d, "log": 1}))     # the signatures name log 0
    assert "co-signed by 0 of 5" in " ".join(verify(other_log, keys))


def test_a_tree_head_without_two_thirds_of_the_peers_is_refused():
    recs, keys = make_log(signers=3)            # 3 of 5 < 2/3
    assert "co-signed by 3 of 5" in " ".join(verify(recs[0], keys))
    recs, keys = make_log(signers=4)
    assert verify(recs[0], keys) == []


@pytest.mark.slow
def test_audit_verify_cli_accepts_a_record_and_rejects_a_tampered_copy(tmp_path):
    recs, keys = make_log()
    (tmp_path / "peers.json").write_text(json.dumps([k.hex() for k in keys]))
    good = tmp_path / "record.json"
    good.write_text(recs[1].to_json())
    d = json.loads(recs[1].to_json())
    d["leaf_index"] = 0
    bad = tmp_path / "tampered.json"
    bad.write_text(json.dumps(d))
    r = run_hfgat("audit", "verify", str(good), "--peers", str(tmp_path / "peers.json"), timeout=60)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr
    r = run_hfgat("audit", "verify", str(bad), "--peers", str(tmp_path / "peers.json"), timeout=60)
    assert r.returncode == 1 and "not included" in r.stdout
    r = run_hfgat("audit", "verify", str(tmp_path / "nope.json"), "--peers", str(tmp_path / "peers.json"), timeout=60)
    assert r.returncode == 2



def test_a_record_signed_in_a_uavs_name_with_another_key_is_refused_against_the_uav_registry(tmp_path):
    recs, keys = make_log()               # UAV 3's events, signed with a key made for the log
    own = recs[0].uav_pub
    others = [public_bytes(Ed25519PrivateKey.generate()) for _ in range(5)]
    # signature, proof, inclusion and co-signatures all hold: only the registry tells
    assert verify(recs[0], keys) == []
    assert verify(recs[0], keys, others[:3] + [own] + others[3:]) == []
    assert verify(recs[0], keys, others) == ["the record's key is not UAV 3's registered key"]
    assert verify(recs[0], keys, others[:2]) == ["the record's key is not UAV 3's registered key"]   # no UAV 3
    (tmp_path / "peers.json").write_text(json.dumps([k.hex() for k in keys]))
    (tmp_path / "uavs.json").write_text(json.dumps([k.hex() for k in others]))
    rec = tmp_path / "record.json"
    rec.write_text(recs[0].to_json())
    r = run_hfgat("audit", "verify", str(rec), "--peers", str(tmp_path / "peers.json"), timeout=60)
    assert r.returncode == 0 and "NOT checked" in r.stdout, r.stdout
    r = run_hfgat("audit", "verify", str(rec), "--peers", str(tmp_path / "peers.json"), "--uavs",
                  str(tmp_path / "uavs.json"), timeout=60)
    assert r.returncode == 1 and "not UAV 3's registered key" in r.stdout, r.stdout
    r = run_hfgat("audit", "verify", str(rec), "--peers", str(tmp_path / "peers.json"), "--uavs",
                  str(tmp_path / "missing.json"), timeout=60)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
