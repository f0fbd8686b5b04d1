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
log = logging.getLogger("groundops")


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
        viser_url=view.url if view else None, viser_port=view.port if view else None, view=view)


def _serve(config, port: int) -> None:
    import uvicorn

    from .app import create_app

    server = uvicorn.Server(uvicorn.Config(create_app(config), host="127.0.0.1", port=port,
                                           log_level="warning", ws_ping_interval=20))
    server.run()


def cmd_server(args: argparse.Namespace) -> int:
    """Run the ground server alone (the sim runs elsewhere)."""
    from .view3d import LanderView

    _sigterm_as_interrupt()
    view = LanderView(port=args.viser_port, vehicle=args.vehicle).start()
    try:
        config = _server_config(args, view=view)
        print(f"ground server: http://127.0.0.1:{args.http_port}/  3D: {view.url}", flush=True)
        _serve(config, args.http_port)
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
        print(f"   console : http://127.0.0.1:{args.http_port}/")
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
        _serve(config, args.http_port)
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


def cmd_router(args: argparse.Namespace) -> int:
    """A zenoh router for rehearsals across several hosts."""
    from .bus import open_session

    listen = args.listen or [args.zenoh]
    session = open_session(listen=listen, connect=args.connect or [], mode="router")
    print(f"zenoh router listening on {', '.join(listen)}; Ctrl-C stops it", flush=True)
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
    p.add_argument("--zenoh", default=DEFAULT_ZENOH, metavar="ENDPOINT")
    p.add_argument("--listen", action="append", metavar="ENDPOINT")
    p.add_argument("--connect", action="append", metavar="ENDPOINT")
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
    p.add_argument("name", choices=["tm", "tc", "archive", "sim", "descent"])
    p.add_argument("--seconds", type=float, default=None,
                   help="duration (tm: default 10 s; sim: default one orbital period)")
    p.add_argument("--count", type=int, default=200, help="samples of latency benchmarks")
    p.set_defaults(func=cmd_bench)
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
