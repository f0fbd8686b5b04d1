"""The ``groundops`` command line (DESIGN §4)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from .errors import GroundopsError

DEFAULT_ZENOH = "tcp/127.0.0.1:7447"
LOOPBACK = "127.0.0.1"
log = logging.getLogger("groundops")


class BindRefused(GroundopsError):
    """A listening address or TLS setting breaks the secure defaults (exit status 2)."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an IP address or ``localhost``) stays on this machine.

    Any other host name counts as reachable from elsewhere (it may resolve to anything).
    """
    import ipaddress

    h = host.strip().strip("[]")
    if h.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def check_bind(address: str, *, allow_remote: bool, tls_cert: Path | None,
               tls_key: Path | None) -> None:
    """Validate the HTTP listening address and TLS files against the secure defaults.

    Loopback (127.0.0.0/8, ::1, localhost) is always allowed, with or without TLS. Any other
    address (0.0.0.0 and :: included) needs ``--allow-remote`` *and* a certificate and key, so
    the console, tokens and commands never cross a network in clear text.

    Raises:
        BindRefused: what is missing, naming the flags to add.
    """
    if (tls_cert is None) != (tls_key is None):
        have, need = ("--tls-cert", "--tls-key") if tls_key is None else ("--tls-key",
                                                                           "--tls-cert")
        raise BindRefused(f"{have} was given without {need}: HTTPS needs both the certificate "
                          "and its private key (PEM files)")
    if tls_cert is not None and tls_key is not None:
        import ssl

        for flag, f in (("--tls-cert", tls_cert), ("--tls-key", tls_key)):
            if not f.is_file():
                raise BindRefused(f"{flag} {f}: no such file; give the path of a PEM file")
        try:
            ssl.create_default_context(ssl.Purpose.CLIENT_AUTH).load_cert_chain(tls_cert,
                                                                                tls_key)
        except (ssl.SSLError, OSError) as exc:
            raise BindRefused(f"--tls-cert {tls_cert} / --tls-key {tls_key} are not a usable "
                              f"PEM certificate and matching private key ({exc}); check that "
                              "the key belongs to the certificate") from None
    if is_loopback(address):
        return
    if not allow_remote:
        raise BindRefused(
            f"--bind {address} would make the ground server reachable from other machines; "
            "add --allow-remote and --tls-cert FILE --tls-key FILE (HTTPS) to do that, or keep "
            f"the default --bind {LOOPBACK} and reach it through an SSH tunnel")
    if tls_cert is None:
        raise BindRefused(
            f"--bind {address} with --allow-remote needs TLS: add --tls-cert FILE --tls-key "
            "FILE (PEM certificate and private key) so logins, tokens and commands are "
            "encrypted")


def _check_bind_args(args: argparse.Namespace) -> None:
    check_bind(args.bind, allow_remote=args.allow_remote, tls_cert=args.tls_cert,
               tls_key=args.tls_key)


def _http_url(args: argparse.Namespace) -> str:
    host = args.bind if ":" not in args.bind else f"[{args.bind}]"
    return f"{'https' if args.tls_cert else 'http'}://{host}:{args.http_port}/"


def _speed(text: str) -> float:
    if text == "max":
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number or 'max', got {text!r}")
    if not value > 0:
        raise argparse.ArgumentTypeError("speed must be positive")
    return value


def _common(p: argparse.ArgumentParser, *, sim: bool = True, server: bool = True) -> None:
    p.add_argument("--zenoh", default=DEFAULT_ZENOH, metavar="ENDPOINT",
                   help="zenoh endpoint of the rehearsal (default %(default)s)")
    p.add_argument("--vehicle", default="lander", help="vehicle id (default %(default)s)")
    p.add_argument("--dictionary", type=Path, default=None,
                   help="spacecraft dictionary YAML (default: the packaged one)")
    if sim:
        p.add_argument("--scenario", default="lunar-orbit", help="scenario (default %(default)s)")
        p.add_argument("--seed", type=int, default=0, help="seed of the run (default 0)")
        p.add_argument("--speed", type=_speed, default=1.0,
                       help="sim seconds per wall second, or 'max' (default 1)")
    if server:
        p.add_argument("--http-port", type=int, default=8000)
        p.add_argument("--viser-port", type=int, default=8080)
        p.add_argument("--archive", type=Path, default=None, metavar="DIR",
                       help="archive directory (default: the user's data directory)")
        p.add_argument("--users", type=Path, default=None, metavar="FILE",
                       help="users file (default: the user's config directory)")
        p.add_argument("--release-expiry-s", type=_positive_seconds, default=None,
                       metavar="SECONDS",
                       help="a held critical command expires unless a flight director "
                            "releases it within this time (default 600)")
        p.add_argument("--bind", default=LOOPBACK, metavar="ADDRESS",
                       help="address the HTTP server listens on (default %(default)s: this "
                            "machine only); any other needs --allow-remote and TLS")
        p.add_argument("--allow-remote", action="store_true",
                       help="allow --bind on an address other machines can reach")
        p.add_argument("--tls-cert", type=Path, default=None, metavar="FILE",
                       help="serve HTTPS with this PEM certificate (chain); needs --tls-key")
        p.add_argument("--tls-key", type=Path, default=None, metavar="FILE",
                       help="PEM private key of --tls-cert")


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"{text!r}: give a positive number of seconds")
    return v


def _users_store(path: Path | None):
    from .auth import UserStore, default_users_path

    return UserStore(path or default_users_path())


def _load_dictionary(path: Path | None):
    from .dictionary import load

    return load(path)


def _zenoh_endpoints(args: argparse.Namespace) -> tuple[list[str], list[str], str]:
    """(listen, connect, session mode) from --zenoh and --zenoh-mode.

    ``listen``: a peer listening on the endpoint; ``connect``: a peer connecting to it; ``client``:
    a client of a ``groundops router`` at the endpoint (for rehearsals across hosts).
    """
    if args.zenoh_mode == "listen":
        return [args.zenoh], [], "peer"
    return [], [args.zenoh], "client" if args.zenoh_mode == "client" else "peer"


# -- sim ---------------------------------------------------------------------------------------
def cmd_sim(args: argparse.Namespace) -> int:
    """Run the onboard sim node alone."""
    from onboard_sim.node import SimNode

    listen, connect, mode = _zenoh_endpoints(args)
    node = SimNode(vehicle=args.vehicle, listen=listen, connect=connect, zenoh_mode=mode,
                   scenario=args.scenario, seed=args.seed, speed=args.speed,
                   dictionary=_load_dictionary(args.dictionary))
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: node.stop())
    print(f"onboard sim: {args.scenario}, seed {args.seed}, speed "
          f"{'max' if math.isinf(args.speed) else args.speed}, zenoh {args.zenoh_mode} "
          f"{args.zenoh}", flush=True)
    node.run(parent_pid=args.parent_pid)
    return 0


# -- server / run --------------------------------------------------------------------------------
def _server_config(args: argparse.Namespace, *, view=None):
    from .app import ServerConfig
    from .archive import default_archive_dir
    from .auth import Authenticator

    store = _users_store(args.users)
    listen, connect, mode = _zenoh_endpoints(args)
    return ServerConfig(
        dictionary=_load_dictionary(args.dictionary), authenticator=Authenticator(store),
        vehicle=args.vehicle, connect=connect, listen=listen, zenoh_mode=mode,
        archive_dir=args.archive or default_archive_dir(),
        viser_url=view.url if view else None, viser_port=view.port if view else None, view=view,
        release_expiry_s=args.release_expiry_s)


def _serve(config, port: int, *, host: str = LOOPBACK, tls_cert: Path | None = None,
           tls_key: Path | None = None) -> None:
    """Serve the app with uvicorn; HTTPS when a certificate and key are given. The caller has
    validated ``host`` and the TLS files with :func:`check_bind`."""
    import uvicorn

    from .app import create_app

    server = uvicorn.Server(uvicorn.Config(
        create_app(config), host=host, port=port, log_level="warning", ws_ping_interval=20,
        ssl_certfile=str(tls_cert) if tls_cert else None,
        ssl_keyfile=str(tls_key) if tls_key else None))
    server.run()


def _serve_args(config, args: argparse.Namespace) -> None:
    _serve(config, args.http_port, host=args.bind, tls_cert=args.tls_cert, tls_key=args.tls_key)


def cmd_server(args: argparse.Namespace) -> int:
    """Run the ground server alone (the sim runs elsewhere)."""
    from .view3d import LanderView

    _check_bind_args(args)          # before anything listens
    _sigterm_as_interrupt()
    view = LanderView(port=args.viser_port, vehicle=args.vehicle).start()
    try:
        config = _server_config(args, view=view)
        print(f"ground server: {_http_url(args)}  3D: {view.url}", flush=True)
        _serve_args(config, args)
    finally:
        view.stop()
    return 0


def _sigterm_as_interrupt() -> None:
    # uvicorn shuts down on SIGTERM and then re-raises it; turning it into KeyboardInterrupt lets
    # our clean-up (stop the sim process, the 3D view) run instead of dying mid-way.
    def handler(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def cmd_run(args: argparse.Namespace) -> int:
    """The whole rehearsal on this machine: sim process, ground server, 3D view."""
    from .auth import ensure_default_users, initial_passwords_path
    from .view3d import LanderView

    _check_bind_args(args)          # before the sim starts or anything listens
    _sigterm_as_interrupt()
    store = _users_store(args.users)
    created = ensure_default_users(store)
    args.zenoh_mode = "connect"   # the sim listens, the server connects
    sim_cmd = [sys.executable, "-m", "groundops", "sim", "--zenoh", args.zenoh,
               "--zenoh-mode", "listen", "--vehicle", args.vehicle, "--scenario", args.scenario,
               "--seed", str(args.seed), "--speed",
               "max" if math.isinf(args.speed) else str(args.speed),
               "--parent-pid", str(os.getpid())]
    if args.dictionary:
        sim_cmd += ["--dictionary", str(args.dictionary)]
    sim = subprocess.Popen(sim_cmd)
    view = None
    try:
        view = LanderView(port=args.viser_port, vehicle=args.vehicle).start()
        config = _server_config(args, view=view)
        print("\n groundops rehearsal")
        print(f"   console : {_http_url(args)}")
        print(f"   3D view : {view.url}")
        print(f"   archive : {config.archive_dir}")
        print(f"   users   : {store.path}")
        if created:
            print("   first run: these users were created (passwords also in "
                  f"{initial_passwords_path(store.path)}):")
            for name, pw in created.items():
                print(f"     {name:10s} {pw}")
        else:
            print(f"   log in with a user of {store.path} (first-run passwords: "
                  f"{initial_passwords_path(store.path)}; add one with "
                  "`groundops users add NAME --role operator`)")
        print("   Ctrl-C stops everything.\n", flush=True)
        _serve_args(config, args)
    finally:
        if sim.poll() is None:
            sim.terminate()
            try:
                sim.wait(timeout=3)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
        if view is not None:
            view.stop()
    return 0


def _endpoint_host(endpoint: str) -> tuple[str, str]:
    """``(protocol, host)`` of a zenoh endpoint such as ``tls/127.0.0.1:7447#iface=lo``."""
    import re

    proto, _, rest = endpoint.partition("/")
    addr = re.split(r"[?#]", rest, maxsplit=1)[0]
    if addr.startswith("["):                       # [v6]:port
        host = addr[1:addr.index("]")] if "]" in addr else addr[1:]
    elif addr.count(":") == 1:                     # host:port
        host = addr.split(":", 1)[0]
    else:                                          # bare address (or path)
        host = addr
    return proto, host


def check_zenoh_endpoints(listen: list[str], connect: list[str], *, allow_remote: bool,
                          tls_certificate: bool) -> None:
    """Secure defaults for a router's endpoints.

    Loopback endpoints are always allowed. One another machine can reach (or that reaches
    another machine) needs ``--allow-remote`` and an encrypted protocol (``tls/`` or
    ``quic/``), so telecommands never cross a network in clear text. A ``tls/``/``quic/``
    listen endpoint needs ``transport/link/tls`` certificates in ``--zenoh-config``.

    Raises:
        BindRefused: naming the endpoint and what to add.
    """
    for kind, endpoints in (("listen", listen), ("connect", connect)):
        for ep in endpoints:
            proto, host = _endpoint_host(ep)
            if kind == "listen" and proto in ("tls", "quic") and not tls_certificate:
                raise BindRefused(
                    f"zenoh {kind} endpoint {ep} needs a certificate: set "
                    "transport.link.tls.listen_certificate and listen_private_key (PEM files) "
                    "in the --zenoh-config file")
            if proto.startswith("unixsock") or is_loopback(host):
                continue
            if not allow_remote:
                raise BindRefused(
                    f"zenoh {kind} endpoint {ep} reaches beyond this machine; add "
                    "--allow-remote (with a tls/ endpoint and certificates in --zenoh-config), "
                    f"or use tcp/{LOOPBACK}:PORT")
            if proto not in ("tls", "quic"):
                raise BindRefused(
                    f"zenoh {kind} endpoint {ep} would carry telecommands in clear text between "
                    f"machines; use tls/{ep.partition('/')[2]} with transport.link.tls "
                    "certificates in --zenoh-config (docs/security.md)")


def router_config(*, zenoh_config: Path | None, listen: list[str] | None,
                  connect: list[str] | None, default_endpoint: str = DEFAULT_ZENOH,
                  allow_remote: bool = False):
    """The router's zenoh config: the user's JSON5 file (access control, TLS, authentication)
    merged with groundops' loopback-safe defaults.

    Precedence: ``--listen``/``--connect`` flags, then the file's endpoints, then
    ``default_endpoint``. Mode is always ``router`` and multicast scouting always off (groundops
    never multicasts); the link lease and the connect retry of :func:`groundops.bus.make_config`
    apply unless the file sets them.

    Returns:
        ``(zenoh.Config, listen endpoints, connect endpoints)``.

    Raises:
        BindRefused: the file cannot be read or parsed, or an endpoint breaks the secure
            defaults (:func:`check_zenoh_endpoints`).
    """
    import zenoh

    from .bus import make_config

    if zenoh_config is None:
        listen, connect = listen or [default_endpoint], connect or []
        conf = make_config(listen=listen, connect=connect, mode="router")
    else:
        try:
            conf = zenoh.Config.from_file(str(zenoh_config))
        except Exception as exc:  # noqa: BLE001 - zenoh raises ZError
            raise BindRefused(f"--zenoh-config {zenoh_config}: {str(exc).split(' at /')[0]}; fix "
                              "the file (zenoh 1.x JSON5 configuration)") from None
        plain = zenoh.Config()

        def endpoints(key: str) -> list[str]:
            if conf.get_json(key) == plain.get_json(key):
                return []          # zenoh's default (all interfaces): not the user's choice
            value = json.loads(conf.get_json(key))
            return list(value.get("router", []) if isinstance(value, dict) else value)

        listen = listen or endpoints("listen/endpoints") or [default_endpoint]
        connect = connect or endpoints("connect/endpoints")
        ours = make_config(listen=listen, connect=connect, mode="router")
        for key in ("transport/link/tx/lease", "scouting/gossip/enabled", "connect/timeout_ms",
                    "connect/exit_on_failure"):
            if conf.get_json(key) == plain.get_json(key):
                conf.insert_json5(key, ours.get_json(key))
        if conf.get_json("scouting/multicast/enabled") == "true":
            print("groundops router: multicast scouting in the config file turned off "
                  "(groundops never multicasts; list endpoints instead)", file=sys.stderr)
        conf.insert_json5("mode", json.dumps("router"))
        conf.insert_json5("listen/endpoints", json.dumps(listen))
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("scouting/multicast/enabled", "false")
    check_zenoh_endpoints(listen, connect, allow_remote=allow_remote,
                          tls_certificate=conf.get_json("transport/link/tls/listen_certificate")
                          != "null")
    return conf, listen, connect


def cmd_router(args: argparse.Namespace) -> int:
    """A zenoh router for rehearsals across several hosts."""
    import zenoh

    conf, listen, connect = router_config(zenoh_config=args.zenoh_config, listen=args.listen,
                                          connect=args.connect, default_endpoint=args.zenoh,
                                          allow_remote=args.allow_remote)
    zenoh.init_log_from_env_or("error")
    try:
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 - zenoh raises ZError
        raise BindRefused(f"the zenoh router did not start: {str(exc).split(' at /')[0]}; check "
                          "the endpoints and the files named in --zenoh-config") from None
    acl = conf.get_json("access_control/enabled") == "true"
    auth = conf.get_json("transport/auth/usrpwd/dictionary_file") != "null"
    print(f"zenoh router listening on {', '.join(listen)}"
          + (f", connected to {', '.join(connect)}" if connect else "")
          + f"; access control {'on' if acl else 'off'}, user/password "
          f"{'required' if auth else 'off'}; Ctrl-C stops it", flush=True)
    stop = {"flag": False}
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.update(flag=True))
    while not stop["flag"]:
        time.sleep(0.2)
    session.close()
    return 0


# -- users ---------------------------------------------------------------------------------------
def cmd_users(args: argparse.Namespace) -> int:
    """Manage the users file."""
    from .auth import read_password_from_stdin_or_tty

    store = _users_store(args.users)
    if args.users_cmd == "add":
        password = read_password_from_stdin_or_tty(f"Password for {args.name}: ")
        user = store.add(args.name, args.role, password, replace=args.replace)
        print(f"user {user.name} ({user.role.value}) saved in {store.path}")
    elif args.users_cmd == "remove":
        store.remove(args.name)
        print(f"user {args.name} removed from {store.path}")
    else:
        for u in store.users():
            print(f"{u.name:20s} {u.role.value}")
    return 0


# -- archive ----------------------------------------------------------------------------------
def cmd_archive(args: argparse.Namespace) -> int:
    """Check (and recover) an archive file."""
    from .archive import run_check

    return run_check(args.file, recover=args.recover, out=args.out, as_json=args.json)


# -- bench --------------------------------------------------------------------------------------
def cmd_bench(args: argparse.Namespace) -> int:
    """Run a benchmark; one JSON object per figure on stdout."""
    from . import bench

    for figure in bench.run(args.name, seconds=args.seconds, count=args.count):
        print(json.dumps(figure), flush=True)
    return 0


# -- proc ---------------------------------------------------------------------------------------
def _proc_dir(args: argparse.Namespace) -> Path | None:
    return getattr(args, "dir", None)


def _proc_load(args: argparse.Namespace):
    from .proc._library import load

    return load(args.procedure, _proc_dir(args))


def _fmt_params(params: dict) -> str:
    """``Procedure.params`` (defaults, ``inspect.Parameter.empty`` when required) in words."""
    import inspect

    return ", ".join(f"{k}={'(required)' if v is inspect.Parameter.empty else repr(v)}"
                     for k, v in params.items())


def cmd_proc_list(args: argparse.Namespace) -> int:
    """Every procedure of the folder: title, status, scenario, parameters."""
    from .proc._library import default_dir, load

    d = _proc_dir(args) or default_dir()
    procs, broken = [], []
    for f in sorted(d.glob("*.py")):
        if f.stem.startswith("_"):
            continue
        try:
            procs.append(load(f))
        except GroundopsError as exc:
            broken.append({"name": f.stem, "path": str(f), "error": str(exc)})
    rows = [pr.summary() for pr in procs]
    if args.json:
        print(json.dumps({"procedures": rows, "unloadable": broken}, indent=1, default=str))
    else:
        if not rows and not broken:
            print(f"no procedures in {d}")
        w = max([len(r["name"]) for r in rows + broken] + [4])
        print(f"{'NAME':{w}s}  {'STATUS':8s}  {'SCENARIO':14s}  TITLE")
        for pr, r in zip(procs, rows):
            print(f"{r['name']:{w}s}  {r['status']:8s}  {str(r.get('scenario') or '-'):14s}  "
                  f"{r['title']}")
            if pr.params:
                print(f"{'':{w}s}  params: {_fmt_params(pr.params)}")
        for b in broken:
            print(f"{b['name']:{w}s}  {'BROKEN':8s}  {'-':14s}  {b['error']}")
    return 1 if broken else 0


def cmd_proc_show(args: argparse.Namespace) -> int:
    """A procedure's header and its source with line numbers."""
    proc = _proc_load(args)
    h = proc.header
    print(f"{proc.title} ({proc.name})  {proc.path}")
    print(f"  status      : {h['status']}")
    print(f"  scenario    : {h.get('scenario', '-')}")
    print(f"  purpose     : {h['purpose']}")
    print("  preconditions:")
    for c in h["preconditions"]:
        print(f"    - {c}")
    for k, v in h.items():
        if k not in ("title", "purpose", "preconditions", "status", "scenario"):
            print(f"  {k:12s}: {v}")
    print(f"  params      : {_fmt_params(proc.params) or 'none'}")
    print("-" * 78)
    for i, line in enumerate(proc.source.splitlines(), 1):
        print(f"{i:4d}  {line}")
    return 0


def _asrun_line(e, top: str = "") -> str:
    """One as-run entry as a terminal line (onboard UTC, step, line, kind, result, text); a
    line in another file than ``top`` (a procedure the run calls) shows as ``NAME:LINE``."""
    from datetime import datetime, timezone

    t = ("--:--:--.---" if e.obt_ns is None else
         datetime.fromtimestamp(e.obt_ns / 1e9, tz=timezone.utc).strftime("%H:%M:%S.%f")[:-3])
    res = "" if e.ok is None else (" PASS" if e.ok else " FAIL")
    at = f" {e.file}:{e.line}" if e.file and e.file != top else f" L{e.line}"
    where = f"[{e.step}" + (at if e.line else "") + "]" if e.step else ""
    return f"{t} {where} {e.kind}{res}: {e.text}"


def _ask(question: str) -> str:
    """input(), echoing the answer when stdin is not a terminal (a script's answers show in
    the transcript). Raises EOFError when stdin is closed."""
    a = input(question).strip()
    if not sys.stdin.isatty():
        print(a, flush=True)
    return a


def _proc_run_on_server(args: argparse.Namespace) -> int:
    """``proc run NAME --server URL --user U``: the run executes on the server."""
    import getpass

    from .proc._remote import run_on_server
    from .proc._validate import parse_params

    user = args.user or getpass.getuser()
    password = (getpass.getpass(f"password for {user}: ") if sys.stdin.isatty()
                else sys.stdin.readline().rstrip("\n"))
    snap = run_on_server(args.server, user, password, args.name,
                         parse_params(args.param or []))
    print(f"run {snap['id']}: {snap['state']}" + (f" ({snap['error']})" if snap.get("error")
                                                  else ""))
    return 0 if snap["state"] == "completed" else 1


def cmd_proc_run(args: argparse.Namespace) -> int:
    """Run a procedure against an embedded lockstep rehearsal; exit 0 only if it completed."""
    import getpass

    from .archive import default_archive_dir
    from .lockstep import LockstepRehearsal
    from .proc._backends import LockstepBackend
    from .proc._runner import Policy, ProcedureRun
    from .proc._validate import parse_params
    from .proc.errors import ProcedureError

    if args.server:
        if args.step:
            raise ProcedureError("--step holds a run on an embedded rehearsal; a run on a server "
                                 "is paused and stepped from the console or with POST "
                                 "/api/runs/{id}/pause|step|resume")
        return _proc_run_on_server(args)
    proc = _proc_load(args)
    params = parse_params(args.param or [])
    policy = Policy.from_file(args.policy) if args.policy else None
    if args.export and Path(args.export).suffix.lower() not in (".md", ".html"):
        raise ProcedureError(f"--export {args.export}: give a .md or .html file name")
    scenario = args.scenario or str(proc.header.get("scenario", "lunar-orbit"))
    archive = args.archive or default_archive_dir()
    user = getpass.getuser()
    reh = LockstepRehearsal(scenario, args.seed, archive_dir=archive)
    try:
        reh.speed = args.speed
        reh.advance(1.0)               # first housekeeping in the ground's store
        run = ProcedureRun(proc, LockstepBackend(reh), params=params, user=user, policy=policy)
        print(f"{proc.title} ({proc.name}) on {scenario}, seed {args.seed}, speed "
              f"{'max' if math.isinf(args.speed) else args.speed}"
              + ("" if policy else "; prompts, releases and failures are asked here"),
              flush=True)
        if args.step:
            run.step_over()            # hold at the first step() marker
        run.start()
        _follow(run, user)
    finally:
        reh.close()
    print(f"{run.state}" + (f": {run.error}" if run.error else ""), flush=True)
    if reh.ground is not None and reh.ground.archive is not None:
        print(f"archive: {reh.ground.archive.path}")
    if args.export:
        out = Path(args.export)
        out.write_text(run.export("html" if out.suffix.lower() == ".html" else "md"))
        print(f"as-run log: {out}")
    return 0 if run.state == "completed" else 1


def _pause_question(run) -> str:
    """Where a paused run holds, as the terminal asks it."""
    snap = run.snapshot()
    where = f"step '{snap['step']}'" if snap["step"] else "the start"
    if snap["line"]:
        where += f", line {snap['line']}"
        if snap["file"] and snap["file"] != run.procedure.name:
            where += f" of {snap['file']}"
    return (f"? paused at {where}: step to the next step, continue, or abort? "
            "[step/continue/abort, Enter steps] ")


def _follow(run, user: str) -> None:
    """Print the run's as-run entries as they come; answer its prompts, critical releases and
    failure decisions from the terminal. Ends when the run logged its end.

    A paused run (``--step`` at each ``step()`` marker, or Ctrl-C at any line) is asked what to
    do: step (run to the next marker and hold), continue, or abort. The lockstep rehearsal does
    not advance while the run holds. Ctrl-C again while it holds aborts the run."""
    from .proc.errors import ProcedureError

    k = 0
    ended = False
    asked: set[int] = set()
    interrupts = 0
    hold_asked = 0
    # A failure holds for a decision only without a policy or with on_failure: hold.
    holds = run.policy is None or run.policy.on_failure == "hold"
    while not ended:
        try:
            new = run.asrun.since(k)
            k += len(new)
            for e in new:
                print(_asrun_line(e, run.procedure.name), flush=True)
                if e.kind == "end":
                    ended = True
                elif (e.kind == "wait" and "waiting for a flight director's release" in e.text
                      and e.data.get("command_id") is not None and run.policy is None):
                    a = _ask(f"  release {e.text.split(' is critical')[0]} as {user}? "
                             "[yes/no] ")
                    if a.lower() in ("y", "yes"):
                        run.backend.release(int(e.data["command_id"]), user=user)
                    else:
                        print("  not released: aborting the run", flush=True)
                        run.abort()
            if ended:
                break
            if run.state == "paused" and run.holds != hold_asked and not run.asrun.since(k):
                hold_asked = run.holds
                while True:
                    a = _ask(_pause_question(run)).lower() or "step"
                    if a in ("step", "continue", "abort"):
                        break
                {"step": run.step_over, "continue": run.resume, "abort": run.abort}[a]()
                interrupts = 0
                time.sleep(0.05)
                continue
            p = run.prompt_pending
            if p is not None and id(p) not in asked:
                asked.add(id(p))
                choices = p.get("choices")
                while True:
                    a = _ask(f"? {p['question']}" + (f" [{'/'.join(choices)}]" if choices else "")
                             + " ")
                    try:
                        run.answer(a)
                        break
                    except ProcedureError as exc:
                        print(f"  {exc}", flush=True)
                        if run.prompt_pending is None:
                            break
            elif (holds and run.state == "failed" and run.failure is not None
                  and not run.asrun.since(k)):
                f = run.failure
                # The as-run failure entry has the line of the failing call itself.
                fe = [e for e in run.asrun.since(0) if e.kind == "failure"]
                line = fe[-1].line if fe and fe[-1].line else f.get("line")
                file = fe[-1].file if fe and fe[-1].line else f.get("file")
                if file and file != run.procedure.name:
                    line = f"{line} of {file}"
                print(f"  failed at step '{f.get('step')}' line {line}: "
                      f"{f.get('error')}", flush=True)
                while True:
                    a = _ask("? retry, skip or abort? [retry/skip/abort] ").lower()
                    if a in ("retry", "skip", "abort"):
                        break
                getattr(run, a)()
                time.sleep(0.05)
            else:
                time.sleep(0.05)
        except EOFError:
            print("stdin closed: aborting the run", flush=True)
            run.abort()
            run.join()
        except KeyboardInterrupt:
            interrupts += 1
            if interrupts > 2:
                raise
            if interrupts == 1 and run.state not in ("paused", "failed"):
                print("\ninterrupt: pausing the run (Ctrl-C again to abort it)", flush=True)
                run.pause()
            else:
                print("\ninterrupt: aborting the run (Ctrl-C again to quit at once)",
                      flush=True)
                run.abort()
    run.join()


def cmd_proc_validate(args: argparse.Namespace) -> int:
    """A validation campaign (groundops.proc._validate); exit 0 only if every run completed."""
    from .proc._validate import approve, parse_params, validate, verdict
    from .proc.errors import ProcedureError

    proc = _proc_load(args)
    if args.approve and (args.only or args.runs < args.min_runs):
        raise ProcedureError(f"--approve needs a full campaign of at least --min-runs "
                             f"{args.min_runs} runs (got --runs {args.runs}"
                             + (", --only" if args.only else "") + ")")
    show = not args.quiet and sys.stderr.isatty()
    try:
        res = validate(proc, runs=args.runs, seed=args.seed, faults=args.faults or [],
                       policy=args.policy, workers=args.workers,
                       params=parse_params(args.param or []), scenario=args.scenario,
                       out=args.out, only=args.only, max_onboard_s=args.max_onboard_s,
                       html_report=args.html, resume=args.resume, progress=show)
    except KeyboardInterrupt:
        print(f"interrupted: the finished runs are reported in {args.out}/report.md "
              "(--resume continues the campaign)", file=sys.stderr)
        return 130
    s = res.summary
    t = s["totals"]
    print(f"{verdict(s)}: {t['completed']} of {t['finished']} runs of {proc.name} completed "
          f"({t['failed']} failed, {t['aborted']} aborted, {t['error']} broken); "
          f"{s['timing']['runs_per_min']} runs/min on {s['timing']['workers']} worker(s)")
    for f in s["failures"][:20]:
        at = (f"{f['line']}" if f.get("file", proc.name) == proc.name
              else f"{f['line']} of {f['file']}")
        print(f"  run {f['index']} (seed {f['seed']}) {f['state']} at step '{f['step']}' line "
              f"{at}" + (f" branch '{f['branch']}'" if f["branch"] else "")
              + (f" faults {'; '.join(f['faults'])}" if f["faults"] else "")
              + f": {f['error']}  [{res.out / f['mcap'] if f['mcap'] else 'no archive'}]")
    if len(s["failures"]) > 20:
        print(f"  ... {len(s['failures']) - 20} more in the report")
    print(f"report: {res.out / 'report.md'}")
    if args.approve:
        if not res.ok:
            print(f"groundops: {proc.name} not approved: {t['completed']} of {t['planned']} runs "
                  "completed; fix the failures above and run the campaign again",
                  file=sys.stderr)
            return 1
        dest = approve(res, proc, min_runs=args.min_runs)
        print(f"approved: {proc.path} status set to approved; report kept in {dest}")
    return 0 if res.ok else 1


def cmd_proc_export(args: argparse.Namespace) -> int:
    """Rebuild as-run logs from an archive's /procedures/asrun topic."""
    from .archive import iter_messages
    from .proc._asrun import AsRunEntry, to_html, to_markdown
    from .proc._backends import ASRUN_TOPIC
    from .proc.errors import ProcedureError

    if not args.file.exists():
        raise ProcedureError(f"{args.file}: no such archive file")
    runs: dict[str, list[AsRunEntry]] = {}
    for m in iter_messages(args.file, topics=[ASRUN_TOPIC]):
        d = m.json()
        try:
            e = AsRunEntry(**d)
        except TypeError as exc:
            raise ProcedureError(f"{args.file}: a {ASRUN_TOPIC} message is not an as-run entry "
                                 f"({exc})") from exc
        runs.setdefault(e.run_id, []).append(e)
    if not runs:
        raise ProcedureError(f"{args.file} holds no as-run log (topic {ASRUN_TOPIC})")
    if args.run is None:
        if len(runs) > 1:
            raise ProcedureError(f"{args.file} holds the runs {', '.join(runs)}: choose one with "
                                 "--run ID")
        run_id = next(iter(runs))
    elif args.run not in runs:
        raise ProcedureError(f"no run {args.run!r} in {args.file}; it holds "
                             f"{', '.join(runs)}")
    else:
        run_id = args.run
    entries = sorted(runs[run_id], key=lambda e: e.seq)
    start = next((e for e in entries if e.kind == "start"), None)
    end = next((e for e in reversed(entries) if e.kind == "end"), None)
    hdr = (start.data.get("header") if start else None) or {}
    title = str(hdr.get("title", run_id))
    name = run_id.rsplit("-", 1)[0]
    user = start.text.rsplit(" started by ", 1)[-1] if start and " started by " in start.text \
        else "-"
    header = {"procedure": f"{title} ({name})", "run": run_id, "user": user,
              "params": start.data.get("params", {}) if start else {},
              "state": end.data.get("state") if end else "unfinished (no end in the archive)",
              "status": hdr.get("status"),
              "branches": ", ".join(end.data.get("branches") or []) or "-" if end else "-",
              "archive": str(args.file)}
    fmt = args.format or ("html" if args.output and args.output.suffix.lower() == ".html"
                          else "md")
    text = (to_html if fmt == "html" else to_markdown)(title, header, entries)
    if args.output:
        args.output.write_text(text)
        print(f"as-run log of {run_id}: {args.output}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def _add_proc_parser(sub) -> None:
    """``groundops proc list|show|run|validate|export`` (procedures, docs/procedures.md)."""
    from .proc._library import MIN_APPROVAL_RUNS

    p = sub.add_parser("proc", help="flight procedures: list, show, run, validate, export")
    ps = p.add_subparsers(dest="proc_cmd", required=True)

    def dir_opt(q: argparse.ArgumentParser) -> None:
        q.add_argument("--dir", type=Path, default=None, metavar="DIR",
                       help="procedures folder (default: the repository's procedures/)")

    q = ps.add_parser("list", help="every procedure: title, status, scenario, parameters")
    dir_opt(q)
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_proc_list)

    q = ps.add_parser("show", help="a procedure's header and source")
    q.add_argument("procedure", help="name in the procedures folder, or a .py path")
    dir_opt(q)
    q.set_defaults(func=cmd_proc_show)

    def run_opts(q: argparse.ArgumentParser) -> None:
        q.add_argument("procedure", help="name in the procedures folder, or a .py path")
        dir_opt(q)
        q.add_argument("--param", action="append", metavar="KEY=VALUE",
                       help="procedure parameter (value read as YAML: 1.5, true, [0,0,1]; "
                            "in a campaign, @run: each run's own procedure seed)")
        q.add_argument("--scenario", default=None,
                       help="scenario (default: the procedure header's)")
        q.add_argument("--policy", type=Path, default=None, metavar="FILE",
                       help="YAML policy answering prompts (answers, default, "
                            "release_critical, releaser, on_failure)")

    q = ps.add_parser("run", help="run a procedure against an embedded lockstep rehearsal")
    run_opts(q)
    q.add_argument("--seed", type=int, default=0, help="scenario seed (default 0)")
    q.add_argument("--speed", type=_speed, default=math.inf,
                   help="sim seconds per wall second, or 'max' (default max)")
    q.add_argument("--archive", type=Path, default=None, metavar="DIR",
                   help="archive directory (default: the user's data directory)")
    q.add_argument("--export", type=Path, default=None, metavar="FILE",
                   help="write the as-run log at the end (.md or .html)")
    q.add_argument("--step", action="store_true",
                   help="hold at each step() marker and ask: step, continue or abort (Ctrl-C "
                        "holds a run at its next line the same way)")
    q.add_argument("--server", default=None, metavar="URL",
                   help="run it on this ground server instead (http://127.0.0.1:8000); the "
                        "password is read from the terminal or stdin")
    q.add_argument("--user", default=None, help="user name on the server (default: you)")
    q.set_defaults(func=cmd_proc_run)

    q = ps.add_parser("validate", help="validation campaign: many dispersed, fault-injected "
                                       "runs; report per step")
    run_opts(q)
    q.add_argument("--runs", type=int, default=20, help="number of runs (default 20)")
    q.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    q.add_argument("--faults", action="extend", nargs="+", metavar="SPEC",
                   help="fault spec FAULT[:K=V,...][@t=LO..HI,p=P], e.g. "
                        "llrf_failed:index=1@t=300..900 or thruster_failed_off:index=0..15@p=0.5")
    q.add_argument("--workers", type=int, default=None,
                   help="parallel processes (default: all cores; 1 runs in this process)")
    q.add_argument("--out", type=Path, required=True, metavar="DIR", help="report folder")
    q.add_argument("--approve", action="store_true",
                   help="if every run completed: keep the report beside the procedure and set "
                        "its status to approved")
    q.add_argument("--min-runs", type=int, default=MIN_APPROVAL_RUNS, metavar="N",
                   help=f"fewest runs that can approve (default {MIN_APPROVAL_RUNS})")
    q.add_argument("--html", action="store_true", help="also write report.html")
    q.add_argument("--only", type=int, nargs="+", metavar="INDEX", default=None,
                   help="run only these run indexes (replay runs of the same campaign)")
    q.add_argument("--max-onboard-s", type=float, default=None, metavar="S",
                   help="abort a run after S onboard seconds (default: no limit)")
    q.add_argument("--resume", action="store_true",
                   help="keep finished runs of an interrupted campaign in --out")
    q.add_argument("--quiet", action="store_true", help="no progress bar")
    q.set_defaults(func=cmd_proc_validate)

    q = ps.add_parser("export", help="as-run log of a run from an archive file")
    q.add_argument("file", type=Path, help="MCAP archive file")
    q.add_argument("--run", default=None, metavar="ID", help="run id (when the file has several)")
    q.add_argument("--format", choices=["md", "html"], default=None,
                   help="md or html (default: from -o's suffix, else md)")
    q.add_argument("-o", "--output", type=Path, default=None, metavar="OUT",
                   help="output file (default: stdout)")
    q.set_defaults(func=cmd_proc_export)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``groundops``."""
    parser = argparse.ArgumentParser(prog="groundops", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="the whole rehearsal on this machine")
    _common(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("sim", help="the onboard sim node alone")
    _common(p, server=False)
    p.add_argument("--zenoh-mode", choices=["listen", "connect", "client"], default="listen",
                   help="listen on --zenoh as a peer (default), connect to it, or be a client of "
                        "a groundops router there")
    p.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("server", help="the ground server alone")
    _common(p, sim=False)
    p.add_argument("--zenoh-mode", choices=["connect", "listen", "client"], default="connect",
                   help="connect to --zenoh as a peer (default), listen on it, or be a client "
                        "of a groundops router there")
    p.set_defaults(func=cmd_server)

    p = sub.add_parser("router", help="a zenoh router for several hosts")
    p.add_argument("--zenoh", default=DEFAULT_ZENOH, metavar="ENDPOINT",
                   help="listen endpoint when neither --listen nor the config file gives one "
                        "(default %(default)s)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT")
    p.add_argument("--connect", action="append", metavar="ENDPOINT")
    p.add_argument("--zenoh-config", type=Path, default=None, metavar="FILE.json5",
                   help="zenoh 1.x JSON5 config (access_control, transport.auth, "
                        "transport.link.tls) merged with the loopback-safe defaults; see "
                        "docs/security.md")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow endpoints beyond this machine (they must be tls/ or quic/)")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("users", help="manage the users file")
    p.add_argument("--users", type=Path, default=None, metavar="FILE")
    us = p.add_subparsers(dest="users_cmd", required=True)
    pa = us.add_parser("add", help="add a user (password from stdin when not a terminal)")
    pa.add_argument("name")
    pa.add_argument("--role", required=True,
                    choices=["viewer", "operator", "flight_director", "conductor"])
    pa.add_argument("--replace", action="store_true", help="replace an existing user")
    pr = us.add_parser("remove", help="remove a user")
    pr.add_argument("name")
    us.add_parser("list", help="list users")
    p.set_defaults(func=cmd_users)

    p = sub.add_parser("archive", help="archive files")
    ars = p.add_subparsers(dest="archive_cmd", required=True)
    pc = ars.add_parser("check", help="report what a file holds; recover a truncated one")
    pc.add_argument("file", type=Path)
    pc.add_argument("--recover", action="store_true",
                    help="rewrite a truncated file (to <stem>.recovered.mcap unless --out)")
    pc.add_argument("--out", type=Path, default=None, help="where to write the recovered file")
    pc.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_archive)

    p = sub.add_parser("bench", help="benchmarks (one JSON object per figure)")
    p.add_argument("name", choices=["tm", "tc", "archive", "sim", "descent", "montecarlo",
                                    "console", "cameras", "vision", "fuzz", "soak", "ingest"])
    p.add_argument("--seconds", type=float, default=None,
                   help="duration (tm: default 10 s; sim: default one orbital period; "
                        "soak: default 600 s)")
    p.add_argument("--count", type=int, default=200,
                   help="samples of latency benchmarks (fuzz: cases, default 100,000)")
    p.set_defaults(func=cmd_bench)

    _add_proc_parser(sub)
    from .montecarlo._cli import add_parser as add_montecarlo

    add_montecarlo(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except GroundopsError as exc:
        print(f"groundops: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
