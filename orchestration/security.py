"""A run's identities and access policy on disk: one random password per identity, the
usrpwd dictionary and the router's Zenoh config, written to `DIR/zenoh/` (docs/SECURITY.md).

Files (the folder is mode 0700; files holding a password are mode 0600):

    DIR/zenoh/<name>.json5          identity of process <name> (robot-r1, plant, camera,
                                    recorder, orchestrator, inject, observer, router):
                                    a Zenoh client config with its usrpwd user and password
    DIR/zenoh/passwords.txt         the router's usrpwd dictionary (`user:password` a line)
    DIR/zenoh/router_config.json5   a complete Zenoh router config: listen endpoints,
                                    usrpwd (dictionary + the router's own identity towards
                                    other routers) and access_control (with several
                                    routers also router_config-2.json5, ..., each with its
                                    own Zenoh id)
    DIR/zenoh/access_control.json5  the policy alone (no secret, mode 0644), to read
    DIR/zenoh/access.json           run id and scenario the files were made for (no secret)
    DIR/zenoh/ros2dds_bridge*.json5 plant = "ros2": ready zenoh-bridge-ros2dds configs
                                    for the robots' side (orchestration.ros2_side), with
                                    the identities ros2dds.json5 and ros2_sim.json5

Passwords come from `secrets` (the OS's CSPRNG), are never logged, and go into no report,
recording or command line: a child gets the *path* of its identity file (`--identity`).
"""

from __future__ import annotations

import json
import os
import secrets
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fleet.errors import ConfigError
from fleet.net import Credentials, RouterAccess, identity_config, load_credentials
from fleet.net.acl import ROS2DDS, ROUTER, access_control, grants
from fleet.scenario import Scenario
from fleet.wire.keys import Keys

ACCESS_DIR = "zenoh"
MANIFEST = "access.json"
DICTIONARY = "passwords.txt"
ROUTER_CONFIG = "router_config.json5"
POLICY = "access_control.json5"
# 24 bytes of the CSPRNG, base64url: 192 bits, and no ':' (the dictionary's separator)
PASSWORD_BYTES = 24


@dataclass(frozen=True)
class RunAccess:
    """The access files of one run: `dir`, each identity's file by name, and what the
    embedded router admits and enforces (`router`)."""

    dir: Path
    identities: dict[str, Path]
    router: RouterAccess

    def identity(self, name: str) -> Path:
        """The identity file of `name`; ConfigError if the run has none for it."""
        path = self.identities.get(name)
        if path is None:
            raise ConfigError(f"{self.dir}: no identity for process {name!r} (identities: "
                              f"{', '.join(sorted(self.identities))})")
        return path

    def credentials(self, name: str) -> Credentials:
        return load_credentials(self.identity(name))


def _write_secret(path: Path, text: str) -> None:
    """Write `text` to `path` readable by its owner only (mode 0600, also when the file
    existed with wider permissions: the mode is set before anything is written)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
    finally:
        os.close(fd)


def router_config(router: RouterAccess, listen: Sequence[str],
                  connect: Sequence[str] = (), zid: str | None = None) -> dict[str, Any]:
    """A complete Zenoh router config (JSON5) enforcing `router`: what `zenohd -c` or
    `zenoh.Config.from_file` takes to run a router of this run (on another host: the
    first router's endpoint in `connect/endpoints`); `zid`: its Zenoh id (several
    routers: the policy names them)."""
    usrpwd: dict[str, Any] = {"dictionary_file": router.dictionary_file}
    if router.credentials is not None:
        usrpwd |= {"user": router.credentials.user, "password": router.credentials.password}
    return {**({"id": zid} if zid is not None else {}),
            "mode": "router", "listen": {"endpoints": list(listen)},
            "connect": {"endpoints": list(connect)},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": usrpwd}},
            "access_control": router.access_control}


def new_zid() -> str:
    """A random Zenoh id: 128 bits in lowercase hex without a leading zero (Zenoh's rule)."""
    return f"{secrets.randbits(127) | (1 << 127):x}"


def router_config_name(i: int) -> str:
    """The file of router `i` (0-based): router_config.json5, then router_config-2.json5..."""
    return ROUTER_CONFIG if i == 0 else ROUTER_CONFIG.replace(".json5", f"-{i + 1}.json5")


def write_access(scenario: Scenario, keys: Keys, out: Path,
                 listen: Sequence[str] = (), routers: int = 1) -> RunAccess:
    """Create the identities and policy of a run of `scenario` under `keys` in
    `out/zenoh/` (new passwords every call) and return them; `listen`: the router's
    endpoints, for router_config.json5; `routers` > 1: one config per router, each with
    its own Zenoh id, which the policy names (`access_control`'s router_zids)."""
    if routers < 1:
        raise ConfigError(f"--routers = {routers}: must be >= 1")
    d = out / ACCESS_DIR
    d.mkdir(parents=True, exist_ok=True)
    os.chmod(d, 0o700)
    by_name = grants(scenario, keys)
    creds = {name: Credentials(name, secrets.token_urlsafe(PASSWORD_BYTES))
             for name in by_name}
    files: dict[str, Path] = {}
    for name, cred in creds.items():
        files[name] = d / f"{name}.json5"
        _write_secret(files[name], json.dumps(identity_config(cred), indent=1) + "\n")
    dictionary = d / DICTIONARY
    _write_secret(dictionary, "".join(f"{c.user}:{c.password}\n" for c in creds.values()))
    zids = tuple(new_zid() for _ in range(routers)) if routers > 1 else ()
    policy = access_control(by_name, zids)
    router = RouterAccess(str(dictionary.resolve()), policy, creds[ROUTER])
    for i in range(routers):
        conf = router_config(router, listen if i == 0 else (), (),
                             zids[i] if zids else None)
        _write_secret(d / router_config_name(i), json.dumps(conf, indent=1))
    if ROS2DDS in creds and scenario.ros2.transport == "bridge":
        # plant = "ros2" through zenoh-bridge-ros2dds: ready configs for the robots' bridges
        from orchestration.ros2_side import ros2_side_files

        for fname, text in ros2_side_files(scenario, creds[ROS2DDS], listen).items():
            _write_secret(d / fname, text)
    (d / POLICY).write_text(json.dumps(policy, indent=1) + "\n")
    (d / MANIFEST).write_text(json.dumps({"run_id": keys.run, "scenario": scenario.name,
                                          "identities": sorted(files)}, indent=1) + "\n")
    return RunAccess(d, files, router)


def load_access(directory: str | Path, run_id: str) -> RunAccess:
    """The access files written before by `write_access` (`orchestrator.py access`) for
    run `run_id`: for a run whose routers were started with its router_config.json5 (`run
    --connect ... --identities DIR`). ConfigError if they are missing or for another run."""
    d = Path(directory)
    if (d / ACCESS_DIR / MANIFEST).is_file():
        d = d / ACCESS_DIR
    try:
        manifest = json.loads((d / MANIFEST).read_text())
        policy = json.loads((d / POLICY).read_text())
        names = [str(n) for n in manifest["identities"]]
        made_for = str(manifest["run_id"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"--identities {directory}: not the access files of a run "
                          f"({MANIFEST}, {POLICY}: {exc})") from None
    if made_for != run_id:
        raise ConfigError(f"--identities {directory}: made for run id {made_for!r}, not "
                          f"{run_id!r} (the policy names the run's keys: give --run-id "
                          f"{made_for})")
    files = {n: d / f"{n}.json5" for n in names}
    router = RouterAccess(str((d / DICTIONARY).resolve()), policy,
                          load_credentials(files[ROUTER]) if ROUTER in files else None)
    return RunAccess(d, files, router)


def startup_hint(access: RunAccess | None, failure: str) -> str:
    """What to add to a start-up `failure` under a policy when processes did not come up
    (not when one exited): a liveliness token the policy does not allow is dropped in
    silence, and the process then looks hung."""
    if access is None or "not up" not in failure:
        return ""
    return (f"; under the run's access policy ({access.dir / POLICY}) a process whose "
            "token or keys it does not allow never comes up: compare with --insecure")


def silence_hint(report: dict[str, Any], access: RunAccess | None) -> str | None:
    """A warning for a secured lockstep run in which expected messages never arrived
    (deliveries a process waited for in vain, commands the plant timed out on) without an
    injected fault to explain them: the router drops a message its policy does not allow without a
    word to the publisher, so that is what a policy missing a rule looks like."""
    if (access is None or report.get("mode") != "lockstep"
            or report.get("faults", {}).get("per_fault")):
        return None
    cats = report.get("communication", {}).get("by_category", {})
    missing = sum(int(c.get("missing", 0)) for c in cats.values())
    timeouts = sum((report.get("plant") or {}).get("command_timeouts", {}).values())
    if not missing and not timeouts:
        return None
    return (f"{missing} expected message(s) never arrived and the plant timed out on "
            f"{timeouts} command(s), with no fault injected: a process may be dead or slow, "
            f"or the run's access policy ({access.dir / POLICY}) may lack a rule (the "
            "router drops what it does not allow, silently); compare with --insecure")


@dataclass(frozen=True)
class AccessConfig:
    """`orchestrator.py access`: write the access files of run `run_id` of `scenario`
    (with `overrides`) to `out_dir/zenoh/`; `listen`: the router's endpoints."""

    scenario: str
    run_id: str
    out_dir: str
    listen: tuple[str, ...] = ()
    overrides: tuple[str, ...] = ()
    routers: int = 1


def main(cfg: AccessConfig) -> int:
    """Write the files and say where they are (never what is in them); 0, or a
    FleetError (exit 2) for a bad scenario or run id."""
    from fleet.scenario import load_scenario
    from orchestration.cli_checks import check_run_id

    check_run_id(cfg.run_id)  # the rule of `run --run-id` too (orchestration.cli_checks)
    scenario = load_scenario(cfg.scenario, cfg.overrides)
    access = write_access(scenario, Keys(cfg.run_id), Path(cfg.out_dir), cfg.listen,
                          cfg.routers)
    configs = ", ".join(router_config_name(i) for i in range(cfg.routers))
    print(f"access files of run {cfg.run_id} ({len(access.identities)} identities) in "
          f"{access.dir}: start the router(s) with {configs}, then `run --connect ENDPOINT "
          f"--run-id {cfg.run_id} --identities {access.dir}`", file=sys.stderr)
    return 0
