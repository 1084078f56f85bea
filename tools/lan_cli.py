"""`hapticworld certs …` and `hapticworld serve inference …`: putting inference on another
machine of the lab (docs/lan.md)."""

from __future__ import annotations

from pathlib import Path

from hw_core.config import ConfigError, load_task


def cmd_certs(args) -> int:
    from hw_core.lan.certs import CertError, create_host

    out = Path(args.out)
    for spec in args.hosts:
        name, _, addresses = spec.partition("=")
        try:
            files = create_host(out, name, [a for a in addresses.split(",") if a])
        except CertError as exc:
            print(f"error: {spec!r}: {exc}")
            return 2
        print(f"{name}: {files.certificate}, {files.private_key} (addresses: {addresses or 'none'})")
    print(f"lab CA: {out / 'ca.pem'} (copy it to every host; keep {out / 'ca.key'} private)")
    return 0


def cmd_serve_inference(args) -> int:
    from hw_core.transport import TransportError
    from processes import inference

    try:
        cfg = load_task(args.config)
    except ConfigError as exc:
        print(f"error: {exc}")
        return 2
    if cfg.transport.mode != "client":
        print(f"error: {args.config}: [transport] mode: an inference host connects to the rig as "
              f"a client (mode = \"client\", connect = [\"tls/<rig address>:<port>\"])")
        return 2
    try:
        return inference.main(["--config", args.config, "--run-dir", args.run_dir])
    except TransportError as exc:
        print(f"error: {exc}")
        return 1


def register(sub) -> None:
    c = sub.add_parser("certs", help="create a lab CA and host certificates for LAN (mutual TLS)",
                       description="Each HOST is NAME=ADDR[,ADDR…]: the certificate's common name "
                                   "(matched by the rig's access control) and its IP addresses or DNS names.")
    c.add_argument("hosts", nargs="+", metavar="NAME=ADDRS", help="e.g. rig=10.0.0.1 inference=10.0.0.2")
    c.add_argument("--out", default="certs", help="folder for ca.pem and <name>.pem/.key")
    c.set_defaults(func=cmd_certs)
    s = sub.add_parser("serve", help="serve a part of the rig from another machine")
    what = s.add_subparsers(dest="what", required=True, metavar="WHAT")
    inf = what.add_parser("inference", help="run the inference process for a rig on the LAN")
    inf.add_argument("--config", required=True, help="an inference-host task config (docs/lan.md)")
    inf.add_argument("--run-dir", default=".")
    inf.set_defaults(func=cmd_serve_inference)
