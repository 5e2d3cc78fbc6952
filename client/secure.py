"""``racbot secure init DIR``: credentials and Zenoh configs for a field where teams cannot touch each other.

Zenoh's own mechanisms do the work: every session authenticates with a user
and password (``transport/auth/usrpwd``), and the router (the field, or a
``racbot router``) enforces ``access_control`` rules on key expressions for
each user.  Nothing unauthenticated connects.  What each role may publish:

- ``blue`` / ``yellow`` (a team's strategy, ``racbot send``): commands to
  its own robots and its own team halt; its own robots' config (read and
  write: a config query can carry changes).
- ``referee``: every command (kickoff placement, halts), the referee keys,
  the ball's placement and disturbances on the simulated field.
- ``robot-<team>-<id>`` (one ``racbot robot``) and ``robots-<team>`` (one
  process hosting several of a team's robots): their robots' state, events,
  liveliness token, config answers and torques.
- ``field``: vision, encoders, truth, the ball's truth and its token (when
  it joins a separate router; the field acting as the router publishes as
  itself).
- ``viewer``: nothing; it watches.

Every authenticated session may subscribe to everything and ask who is
alive.  Files: ``passwords.txt`` (the router's dictionary), ``router.json5``
(for ``racbot field --listen ...`` or ``racbot router``), and one
``<role>.json5`` a role, each used with ``--zenoh-config``; all written
readable by their owner only.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Iterable

from racbot.wire.keys import TEAMS, Keys, parse_robots

# Zenoh's message kinds, as its access_control rules name them.
_EVERY_MESSAGE = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                  "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
_WATCH = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
ROUTER_USER = "router"
DEFAULT_ROBOTS = "blue:0-5,yellow:0-5"


def roles(robots: Iterable[tuple[str, int]]) -> list[str]:
    """Every user ``init`` writes, the router's first."""
    robots = sorted(set(robots))
    teams = sorted({team for team, _ in robots}, key=TEAMS.index)
    return [ROUTER_USER, "field", "referee", "viewer", *TEAMS,
            *(f"robots-{team}" for team in teams), *(f"robot-{team}-{rid}" for team, rid in robots)]


def _rule(rule_id: str, messages: Iterable[str], key_exprs: Iterable[str], flows=("ingress",)) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": list(flows), "messages": list(messages),
            "key_exprs": list(key_exprs)}


def _robot_keys(keys: Keys, team: str, rid: int | str) -> dict[str, list[str]]:
    base = f"{keys.prefix}/robot/{team}/{rid}"
    return {"put": [f"{base}/state", f"{base}/event", f"{keys.prefix}/sim/{team}/{rid}/torque"],
            "token": [f"{base}/alive"], "config": [f"{base}/config"]}


def access_control(keys: Keys, robots: Iterable[tuple[str, int]]) -> dict:
    """The router's ``access_control`` section: deny by default, each user allowed its own keys."""
    p = keys.prefix
    robots = sorted(set(robots))
    rules = [
        # What the router sends on: everything on the field's keys, to any authenticated session.
        _rule("send-on", _EVERY_MESSAGE, [f"{p}/**"], flows=("egress",)),
        _rule("watch", _WATCH, [f"{p}/**"]),
        # Routers of one mesh trust each other: each has already checked its own sessions.
        _rule("mesh", _EVERY_MESSAGE, [f"{p}/**"]),
        _rule("field", ("put",), [f"{p}/vision/**", f"{p}/sim/*/*/encoder", f"{p}/sim/*/*/truth",
                                  f"{p}/sim/ball/truth"]),
        _rule("field-token", ("liveliness_token",), [f"{p}/sim/alive"]),
        _rule("referee", ("put",), [f"{p}/cmd/**", f"{p}/team/*/cmd/**", f"{p}/robot/*/*/cmd/**", f"{p}/referee",
                                    f"{p}/sim/ball/place", f"{p}/sim/disturb"]),
        _rule("referee-serve", ("declare_queryable", "reply"), [f"{p}/referee/cmd"]),
        _rule("referee-ask", ("query",), [f"{p}/referee/cmd", f"{p}/robot/*/*/config"]),
    ]
    for team in TEAMS:
        rules.append(_rule(f"team-{team}", ("put",), [f"{p}/robot/{team}/*/cmd/**", f"{p}/team/{team}/cmd/**"]))
        rules.append(_rule(f"team-{team}-config", ("query",), [f"{p}/robot/{team}/*/config"]))
    hosts: dict[str, list[tuple[str, int | str]]] = {f"robot-{t}-{i}": [(t, i)] for t, i in robots}
    hosts.update({f"robots-{team}": [(team, "*")] for team in {t for t, _ in robots}})
    for user, hosted in hosts.items():
        for what, messages in (("put", ("put",)), ("token", ("liveliness_token",)),
                               ("config", ("declare_queryable", "reply"))):
            exprs = [k for team, rid in hosted for k in _robot_keys(keys, team, rid)[what]]
            rules.append(_rule(f"{user}-{what}", messages, exprs))
    users = roles(robots)
    subjects = [{"id": user, "usernames": [user]} for user in users]
    policies = [{"rules": ["send-on", "watch"], "subjects": users},
                {"rules": ["mesh"], "subjects": [ROUTER_USER]},
                {"rules": ["field", "field-token"], "subjects": ["field"]},
                {"rules": ["referee", "referee-serve", "referee-ask"], "subjects": ["referee"]},
                *({"rules": [f"team-{team}", f"team-{team}-config"], "subjects": [team]} for team in TEAMS),
                *({"rules": [f"{user}-put", f"{user}-token", f"{user}-config"], "subjects": [user]} for user in hosts)]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _session(user: str, password: str) -> dict:
    return {"scouting": {"multicast": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": False}, "auth": {"usrpwd": {"user": user, "password": password}}}}


def init(directory: str | Path, robots: Iterable[tuple[str, int]], prefix: str = "racbot",
         force: bool = False) -> dict[str, Path]:
    """Write the credentials and one Zenoh config a role into ``directory``; ``{role: file}``.

    Refuses (FileExistsError) to overwrite earlier credentials unless ``force``: the processes
    running with them would be locked out.
    """
    robots = sorted(set(robots))
    out = Path(directory).resolve()
    dictionary = out / "passwords.txt"
    if dictionary.exists() and not force:
        raise FileExistsError(f"{dictionary} exists: credentials were written there before (--force replaces "
                              f"them, and every process must then be started again with the new files)")
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    passwords = {user: secrets.token_urlsafe(18) for user in roles(robots)}
    files: dict[str, Path] = {}

    def write(path: Path, text: str) -> None:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.fchmod(fd, 0o600)  # the mode above applies to a new file only, not one --force rewrites
        with os.fdopen(fd, "w") as fh:
            fh.write(text)

    write(dictionary, "".join(f"{user}:{pw}\n" for user, pw in passwords.items()))
    for user, pw in passwords.items():
        conf = _session(user, pw)
        if user == ROUTER_USER:
            conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(dictionary)
            conf["access_control"] = access_control(Keys(prefix), robots)
        files[user] = out / f"{user}.json5"
        write(files[user], json.dumps(conf, indent=2) + "\n")
    return files


def add_secure_args(sub) -> None:
    import argparse

    sc = sub.add_parser("secure", help="credentials and access rules for a field teams share (Zenoh auth + ACL)",
                        formatter_class=argparse.RawDescriptionHelpFormatter, epilog="""examples:
  racbot secure init field-secrets --robots blue:0-2,yellow:0-2
  racbot field --robots blue:0-2,yellow:0-2 --zenoh-config field-secrets/router.json5
  racbot robot --team blue --id 0,1,2 --zenoh-config field-secrets/robots-blue.json5
  racbot send blue/0 set-position 1 0 0 --zenoh-config field-secrets/blue.json5""")
    actions = sc.add_subparsers(dest="action", required=True)
    it = actions.add_parser("init", help="write credentials and one Zenoh config a role into DIR")
    it.add_argument("directory", metavar="DIR")
    it.add_argument("--robots", default=DEFAULT_ROBOTS, help=f"the field's robots (default {DEFAULT_ROBOTS})")
    it.add_argument("--prefix", default="racbot", help="the field's key prefix (default racbot)")
    it.add_argument("--force", action="store_true", help="replace credentials written there before")
    it.set_defaults(func=_init_command)


def _init_command(args) -> int:
    import sys

    try:
        robots = parse_robots(args.robots)
        files = init(args.directory, robots, prefix=args.prefix, force=args.force)
    except (ValueError, FileExistsError, OSError) as exc:
        print(f"racbot secure: {exc}", file=sys.stderr)
        return 2
    uses = {ROUTER_USER: "racbot field --listen ... (or racbot router)", "field": "racbot field joining a router",
            "referee": "racbot referee (and a viewer that may steer)", "viewer": "racbot view (watches only)",
            **{team: f"{team}'s strategy, racbot send to {team}'s robots" for team in TEAMS}}
    for user, path in files.items():
        use = uses.get(user) or (f"racbot robot --team {user.split('-')[1]} --id ..." if user.startswith("robots-")
                                 else f"racbot robot --team {user.split('-')[1]} --id {user.split('-')[2]}")
        print(f"{str(path):50s} {use}")
    print(f"each with --zenoh-config FILE; keep {files[ROUTER_USER].parent} private: it holds every password")
    return 0
