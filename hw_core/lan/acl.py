"""The zenoh access-control policy of a rig that takes predictions from another machine.

Enforced by the rig's hub (the supervisor's zenoh router), which is the only door into the rig:
- processes on the rig itself (links on the loopback interface) may do everything;
- a host whose TLS certificate (signed by the lab CA) has a common name in `inference_hosts`
  may publish only its predictions, its heartbeat and its liveliness token, and may subscribe
  to the rig's topics (it needs the leader state, ticks, status and episode events);
- anything else is denied (default_permission = deny): no other host can publish torque,
  commands or predictions. A host without a certificate from the lab CA cannot even connect.
"""

from __future__ import annotations

ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def rig_access_control(rig: str, inference_hosts: list[str]) -> dict:
    prefix = f"hw/{rig}"
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [
            {"id": "local_all", "permission": "allow", "messages": ALL_MESSAGES,
             "flows": ["ingress", "egress"], "key_exprs": ["**"]},
            {"id": "inference_publishes", "permission": "allow", "flows": ["ingress"],
             "messages": ["put", "liveliness_token"],
             "key_exprs": [f"{prefix}/world/prediction", f"{prefix}/heartbeat/inference",
                           f"{prefix}/alive/inference"]},
            {"id": "inference_subscribes", "permission": "allow", "flows": ["ingress"],
             "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
             "key_exprs": [f"{prefix}/**"]},
            {"id": "rig_to_inference", "permission": "allow", "flows": ["egress"],
             "messages": ["put", "liveliness_token", "declare_subscriber", "declare_liveliness_subscriber"],
             "key_exprs": [f"{prefix}/**"]},
        ],
        "subjects": [
            {"id": "this_machine", "interfaces": ["lo"]},
            {"id": "inference_hosts", "cert_common_names": list(inference_hosts)},
        ],
        "policies": [
            {"id": "local", "rules": ["local_all"], "subjects": ["this_machine"]},
            {"id": "inference", "rules": ["inference_publishes", "inference_subscribes", "rig_to_inference"],
             "subjects": ["inference_hosts"]},
        ],
    }
