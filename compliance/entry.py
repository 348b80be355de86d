"""The critical-event entry (layer 3, made by the UAVs, checked by the ledger peers): a
critical event (a reflexive manoeuvre, a geofence approach) yields zero-knowledge compliance proofs (altitude under the ceiling, speed
under the limit) on Pedersen commitments, signed with the UAV's Ed25519 key and handed
to a ledger peer, which appends it to its witnessed audit log and stores the audit
record in the DHT under hash(proof).

Each range proof has as many bits as the cap needs: the proof shows cap - value in
[0, 2^bits), i.e. value <= cap, and an honest value >= 0 has cap - value <= cap <
2^bit_length(cap). The size depends on the public cap only (400 m in dm: 12 bits,
15 m/s in cm/s: 11), not on the value."""

from __future__ import annotations

from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from hfgat.ledger_wire import CriticalEvent

from .zk import bundle, prove_at_most

ALT_SCALE = 10     # altitude committed in decimetres
SPEED_SCALE = 100  # speed committed in cm/s


def cap_bits(cap: int) -> int:
    """Bits of the range proof for a cap (units): enough for cap - value, value >= 0."""
    return max(1, int(cap).bit_length())


class NonCompliant(Exception):
    """The UAV cannot prove the rule: it is breaking it (no proof exists)."""


def critical_event(key: Ed25519PrivateKey, uav: int, t: float, kind: str, altitude: float, speed: float,
                   altitude_cap: float, speed_cap: float) -> bytes:
    """The signed submission of one critical event (msgpack), ready for a ledger peer."""
    event = f"{kind}|uav={uav}|t={t:.2f}"
    alt, alt_cap = max(0, round(altitude * ALT_SCALE)), round(altitude_cap * ALT_SCALE)
    spd, spd_cap = round(speed * SPEED_SCALE), round(speed_cap * SPEED_SCALE)
    if alt > alt_cap:
        raise NonCompliant(f"altitude {altitude:.1f} m above the cap {altitude_cap:.0f} m")
    if spd > spd_cap:
        raise NonCompliant(f"speed {speed:.1f} m/s above the limit {speed_cap:.1f} m/s")
    ctx = event.encode()
    spd = max(0, spd)
    p_alt, _ = prove_at_most("altitude_dm", alt, alt_cap, cap_bits(alt_cap), ctx)
    p_spd, _ = prove_at_most("speed_cm_s", spd, spd_cap, cap_bits(spd_cap), ctx)
    return CriticalEvent.signed(key, uav, event, bundle([p_alt, p_spd])).to_bytes()
