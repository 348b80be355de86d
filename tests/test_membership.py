"""The ledger membership (hfgat.membership): one type in every process config, checked
in one place, carried through the configs' JSON unchanged."""

import pytest

from hfgat.config import from_dict, to_dict
from hfgat.errors import ConfigError
from hfgat.identity import peer_key, public_bytes, region_key
from hfgat.membership import LedgerMembership

PEERS = tuple(public_bytes(peer_key(3, i)).hex() for i in range(4))
AUTHORITIES = tuple(public_bytes(region_key(3, r)).hex() for r in range(2))


def test_no_ledger_is_the_default_and_has_no_decision_stream():
    m = LedgerMembership()
    m.check()
    assert not m.enabled and m.decision_stream("hfgat/m") is None


def test_a_full_membership_gives_the_decision_stream_of_its_keys():
    m = LedgerMembership(4, PEERS, AUTHORITIES)
    m.check()
    stream = m.decision_stream("hfgat/m")
    assert m.enabled and stream.quorum.need == 2 and stream.authorities == [bytes.fromhex(a) for a in AUTHORITIES]


@pytest.mark.parametrize("m,match", [
    (LedgerMembership(4, PEERS[:3], AUTHORITIES), r"ledger.peer_keys: one public key per ledger peer \(4\), got 3"),
    (LedgerMembership(0, PEERS), r"one public key per ledger peer \(0\), got 4"),
    (LedgerMembership(4, ("zz",) * 4, AUTHORITIES), "ledger.peer_keys: expected Ed25519 public keys as 64-digit hex"),
    (LedgerMembership(4, (PEERS[0],) * 4, AUTHORITIES), "ledger.peer_keys: 1 distinct of 4"),
    (LedgerMembership(4, PEERS, ("ab",)), "ledger.authority_keys: every key must be 32 bytes"),
    (LedgerMembership(4, PEERS), "ledger.authority_keys: the regions' public keys"),
    (LedgerMembership(4, (), AUTHORITIES), "ledger.peer_keys: the ledger peers' public keys"),
    (LedgerMembership(-1), r"ledger.peers: expected 0 or more"),
])
def test_an_inconsistent_membership_is_a_config_error_naming_the_field(m, match):
    with pytest.raises(ConfigError, match=match):
        m.check()
    if m.enabled:
        with pytest.raises(ConfigError, match=match):
            m.decision_stream("hfgat/m")


def test_a_ledger_peer_may_derive_the_keys_and_take_any_region_s_decisions():
    LedgerMembership(4).check(member=True)
    LedgerMembership(4, PEERS).check(member=True)
    with pytest.raises(ConfigError, match="one public key per ledger peer"):
        LedgerMembership(4, PEERS[:2]).check(member=True)


def test_a_membership_goes_through_a_config_s_json_and_back():
    m = LedgerMembership(4, PEERS, AUTHORITIES)
    assert to_dict(m) == {"peers": 4, "peer_keys": list(PEERS), "authority_keys": list(AUTHORITIES)}
    assert from_dict(LedgerMembership, to_dict(m)) == m
    with pytest.raises(ConfigError, match="config.ledger_keys|unknown key 'ledger_keys'"):
        from_dict(LedgerMembership, {"ledger_keys": list(PEERS)})


def test_every_process_config_holds_the_one_membership():
    from agents.agent import AgentConfig
    from ledger.peer import PeerConfig
    from regional_server.server import ServerConfig
    from sim_world.process import WorldConfig

    m = LedgerMembership(4, PEERS, AUTHORITIES)
    world = from_dict(WorldConfig, {"run": "r", "connect": [], "spec": {}, "out": "o", "ledger": to_dict(m)})
    server = from_dict(ServerConfig, {"run": "r", "connect": [], "region": 0, "index": 0, "members": [0], "theta0": [0.0],
                                      "out": "o", "ledger": to_dict(m)})
    peer = from_dict(PeerConfig, {"run": "r", "connect": [], "index": 0, "ledger": to_dict(m)})
    agent = AgentConfig(run="r", uav=0, connect=(), seed=3, boxes=(), ledger=m)
    assert world.ledger == server.ledger == peer.ledger == agent.ledger == m and peer.peers == 4
    assert AgentConfig(run="r", uav=0, connect=(), seed=3, boxes=()).ledger == LedgerMembership()


def test_a_peer_checks_its_own_key_against_the_membership_s(tmp_path):
    """The launcher gives its peers the whole membership: a peer without a key file then
    checks the key its seed derives against its own entry in peer_keys."""
    from ledger.peer import PeerConfig, identity

    key, pubs = identity(PeerConfig("r", (), 1, LedgerMembership(4, PEERS), seed=3))
    assert public_bytes(key).hex() == PEERS[1] and [p.hex() for p in pubs] == list(PEERS)
    assert [p.hex() for p in identity(PeerConfig("r", (), 1, LedgerMembership(4), seed=3))[1]] == list(PEERS)
    with pytest.raises(ConfigError, match="the key the run seed derives: its public key is not member 1's"):
        identity(PeerConfig("r", (), 1, LedgerMembership(4, PEERS), seed=4))
    (tmp_path / "k").write_bytes(bytes(32))
    with pytest.raises(ConfigError, match="give both"):
        identity(PeerConfig("r", (), 1, LedgerMembership(4), key_file=str(tmp_path / "k")))
