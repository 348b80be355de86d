"""The routers' access control, generated from an enrolled deployment: default deny, and
each common name may send only on its own keys.

Zenoh checks a message where it enters the router (ingress, the sender's link) and where
it leaves (egress, the receiver's link). So every member may *receive* anything of its
run (subscribe, watch liveliness, take deliveries), and *sending* is granted per role:

- ``uav-<i>``: its actions (``world/act/<i>``, which carry its broadcasts), its model
  updates (``fl/*/grad/<i>``), critical events to any ledger peer, its liveliness token;
  like every UAV, server and peer, its own report at the end (``report/<its name>``);
- ``world``: observations, progress and done;
- ``region-<r>-<k>``: region r's model and threat scores, the global model, decisions
  submitted to the ledger;
- ``ledger-<i>``: gossip, tree heads, its own ordered stream, the DHT's queries and
  replies;
- ``operator`` (the launcher or a person): start and stop;
- ``router-<j>``: everything, in both directions (a router forwards for its clients;
  each router checks its own clients, so a client's limits hold on every path).

A message in another member's name is dropped at the first router. What the transport
cannot tell apart (two UAVs may both send critical events to peer 0) is told apart by the
signatures inside the messages.
"""

from __future__ import annotations

from .keys import Keys
from .pki import Deployment, ledger_cn, region_cn, router_cn, uav_cn

RECEIVE_INGRESS = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
RECEIVE_EGRESS = ["put", "liveliness_token", "reply", "declare_subscriber", "declare_queryable"]
"""what a member is handed: messages, tokens and replies, and the declarations of who
subscribes or answers where (a session that declared a publisher sends only where it
knows a subscriber: without them its messages stop at its own session)"""
ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "declare_queryable", "reply", "liveliness_token",
                "declare_liveliness_subscriber", "liveliness_query"]


def sends(deployment: Deployment) -> dict[str, dict[str, list[str]]]:
    """Per common name, per message kind, the keys (relative to the run's base) it may
    send; routers are left out (they may do everything)."""
    out: dict[str, dict[str, list[str]]] = {}
    for i in range(deployment.uavs):
        out[uav_cn(i)] = {"put": [f"world/act/{i}", f"fl/*/grad/{i}", "ledger/store/*", f"report/{uav_cn(i)}"],
                          "liveliness_token": [f"alive/uav/{i}"]}
    out["world"] = {"put": ["world/obs/*", "ctl/progress", "ctl/done"], "liveliness_token": ["alive/world/0"]}
    for r in range(deployment.regions):
        for k in (0, 1):
            out[region_cn(r, k)] = {"put": [f"fl/{r}/model", f"fl/{r}/threat", "fl/-1/model", "ledger/submit/*",
                                             f"report/{region_cn(r, k)}"],
                                    "liveliness_token": [f"alive/region/{r}.{k}"]}
    for i in range(deployment.ledger_peers):
        out[ledger_cn(i)] = {"put": ["ledger/events", "ledger/sync/*", "ledger/sth/*", f"ledger/ordered/{i}",
                                     f"report/{ledger_cn(i)}"],
                             "liveliness_token": [f"alive/ledger/{i}"],
                             "query": ["dht/**"], "declare_queryable": ["dht/**"], "reply": ["dht/**"]}
    out["operator"] = {"put": ["ctl/start", "ctl/stop"], "liveliness_token": ["alive/launcher/*"]}
    return out


def access_control(deployment: Deployment) -> dict:
    """Zenoh's ``access_control`` for the routers of ``deployment``."""
    base = Keys(deployment.run).base
    everything = [f"{base}/**"]
    rules = [{"id": "receive", "messages": RECEIVE_INGRESS, "flows": ["ingress"], "permission": "allow",
              "key_exprs": everything},
             {"id": "deliver", "messages": RECEIVE_EGRESS, "flows": ["egress"], "permission": "allow",
              "key_exprs": everything},
             {"id": "router", "messages": ALL_MESSAGES, "flows": ["ingress", "egress"], "permission": "allow",
              "key_exprs": everything},
             # a queryable is handed its queries on egress
             {"id": "dht-serve", "messages": ["query"], "flows": ["egress"], "permission": "allow",
              "key_exprs": [f"{base}/dht/**"]}]
    subjects = [{"id": "routers", "cert_common_names": [router_cn(j) for j in range(deployment.routers)]},
                {"id": "members", "cert_common_names": sorted(deployment.members)}]
    policies = [{"id": "routers", "rules": ["router"], "subjects": ["routers"]},
                {"id": "members", "rules": ["receive", "deliver"], "subjects": ["members"]}]
    for cn, grants in sends(deployment).items():
        if cn not in deployment.members:
            continue
        ids = []
        for kind, keys in grants.items():
            rid = f"{cn}-{kind}"
            rules.append({"id": rid, "messages": [kind], "flows": ["ingress"], "permission": "allow",
                          "key_exprs": [f"{base}/{k}" for k in keys]})
            ids.append(rid)
        if cn.startswith("ledger-"):
            ids.append("dht-serve")
        subjects.append({"id": cn, "cert_common_names": [cn]})
        policies.append({"id": cn, "rules": ids, "subjects": [cn]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}
