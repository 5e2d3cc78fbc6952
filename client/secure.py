"""``racbot secure init DIR``: credentials and Zenoh configs for a field where teams cannot touch each other.

Zenoh's own mechanisms do the work.  Every link is TLS with mutual
authentication (``transport/link/tls``, ``enable_mtls``): the router shows
a certificate for the addresses it listens on, every session shows one
for its role, both signed by a certificate authority made here for this
field alone.  On top, every session names its role with a user and
password (``transport/auth/usrpwd``).  The router (the field, or a
``racbot router``) admits a session as a role only when its certificate's
common name and its user name are both that role's, and enforces
``access_control`` rules on key expressions for each role.  Nothing
unauthenticated connects.  What each role may publish:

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
- ``router``: the field's routers (the field, and ``racbot router``s of the
  field's); they trust each other, each having checked its own sessions.
- ``router-<team>`` (``--team-router``): a router the team runs on its own
  machine, which the team's processes connect to.  The field's router lets
  it pass on only what the team's roles may: a team that switches its
  router's rules off still cannot touch the other team's robots.

Every authenticated session may subscribe to everything and ask who is
alive.  Files: ``passwords.txt`` (the router's dictionary), ``ca.pem`` (the
authority's certificate; its key is never written, so nobody can make
another certificate for this field: ``--force`` makes a new field's worth),
``router.json5`` (for ``racbot field`` or ``racbot router``), ``router-<team>.json5``
and ``passwords-<team>.txt`` (a team's router and its dictionary: that team's
passwords only), and one
``<role>.json5`` a role, each used with ``--zenoh-config``.  Each role's
file is whole: its password, certificate, key, the authority and the
router endpoints to connect to, so a team is handed one file.  All are
written readable by their owner only.
"""

from __future__ import annotations

import base64
import datetime
import ipaddress
import json
import os
import secrets
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from racbot.wire.keys import TEAMS, Keys, parse_robots

# Zenoh's message kinds, as its access_control rules name them.
_EVERY_MESSAGE = ("put", "delete", "declare_subscriber", "query", "declare_queryable", "reply",
                  "liveliness_token", "declare_liveliness_subscriber", "liveliness_query")
_WATCH = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
ROUTER_USER = "router"
DEFAULT_ROBOTS = "blue:0-5,yellow:0-5"
DEFAULT_ROUTER = "tls/127.0.0.1:7447"
CERT_DAYS = 400  # a season and a bit: run init again for the next one


def roles(robots: Iterable[tuple[str, int]], team_routers: Iterable[str] = ()) -> list[str]:
    """Every user ``init`` writes, the router's first; ``team_routers``: the teams with a router of their own."""
    robots = sorted(set(robots))
    teams = sorted({team for team, _ in robots}, key=TEAMS.index)
    return [ROUTER_USER, *(f"{ROUTER_USER}-{team}" for team in TEAMS if team in team_routers),
            "field", "referee", "viewer", *TEAMS,
            *(f"robots-{team}" for team in teams), *(f"robot-{team}-{rid}" for team, rid in robots)]


def team_roles(team: str, robots: Iterable[tuple[str, int]]) -> list[str]:
    """The roles that are ``team``'s own: its strategy's and its robots' processes'."""
    mine = sorted(rid for t, rid in set(robots) if t == team)
    return [team, *([f"robots-{team}"] if mine else []), *(f"robot-{team}-{rid}" for rid in mine)]


def _rule(rule_id: str, messages: Iterable[str], key_exprs: Iterable[str], flows=("ingress",)) -> dict:
    return {"id": rule_id, "permission": "allow", "flows": list(flows), "messages": list(messages),
            "key_exprs": list(key_exprs)}


def _robot_keys(keys: Keys, team: str, rid: int | str) -> dict[str, list[str]]:
    base = f"{keys.prefix}/robot/{team}/{rid}"
    bus = [f"{keys.prefix}/sim/{team}/torques"] if rid == "*" else []  # a team's host drives its robots as one
    return {"put": [f"{base}/state", f"{base}/event", f"{keys.prefix}/sim/{team}/{rid}/torque", *bus],
            "token": [f"{base}/alive"], "config": [f"{base}/config"]}


def access_control(keys: Keys, robots: Iterable[tuple[str, int]], team_routers: Iterable[str] = ()) -> dict:
    """The router's ``access_control`` section: deny by default, each user allowed its own keys.

    ``team_routers``: the teams with a router of their own (``router-<team>``), which may pass on
    what that team's roles may publish and nothing more.
    """
    p = keys.prefix
    robots = sorted(set(robots))
    team_routers = [team for team in TEAMS if team in team_routers]
    rules = [
        # What the router sends on: everything on the field's keys, to any authenticated session.
        _rule("send-on", _EVERY_MESSAGE, [f"{p}/**"], flows=("egress",)),
        _rule("watch", _WATCH, [f"{p}/**"]),
        # The field's routers trust each other: each has already checked its own sessions.  A team's
        # router is trusted with its team's rights only (the team runs it).
        _rule("mesh", _EVERY_MESSAGE, [f"{p}/**"]),
        _rule("field", ("put",), [f"{p}/vision/**", f"{p}/sim/*/*/encoder", f"{p}/sim/*/encoders", f"{p}/sim/*/*/truth",
                                  f"{p}/sim/ball/truth"]),
        _rule("field-token", ("liveliness_token",), [f"{p}/sim/alive"]),
        _rule("referee", ("put",), [f"{p}/cmd/**", f"{p}/team/*/cmd/**", f"{p}/robot/*/*/cmd/**", f"{p}/referee",
                                    f"{p}/sim/ball/place", f"{p}/sim/disturb"]),
        _rule("referee-serve", ("declare_queryable", "reply"), [f"{p}/referee/cmd"]),
        # Not the robots' config: only a robot's own team may ask (a config query can carry changes).
        _rule("referee-ask", ("query",), [f"{p}/referee/cmd"]),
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
    users = roles(robots, team_routers)
    routers = [ROUTER_USER, *(f"{ROUTER_USER}-{team}" for team in team_routers)]
    # A role is its certificate and its password together: either alone is no one.  A router is its
    # certificate: the router that accepted a mesh link has no password to show the one that opened it.
    subjects = [{"id": user, "cert_common_names": [user], **({} if user in routers else {"usernames": [user]})}
                for user in users]

    def rights(user: str) -> list[str]:
        if user in TEAMS:
            return [f"team-{user}", f"team-{user}-config"]
        return [f"{user}-put", f"{user}-token", f"{user}-config"]
    policies = [{"rules": ["send-on", "watch"], "subjects": users},
                {"rules": ["mesh"], "subjects": [ROUTER_USER]},
                *({"rules": [r for user in team_roles(team, robots) for r in rights(user)],
                   "subjects": [f"{ROUTER_USER}-{team}"]} for team in team_routers),
                {"rules": ["field", "field-token"], "subjects": ["field"]},
                {"rules": ["referee", "referee-serve", "referee-ask"], "subjects": ["referee"]},
                *({"rules": rights(user), "subjects": [user]} for user in (*TEAMS, *hosts))]
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_host(endpoint: str) -> str:
    """The host of a ``tls/HOST:PORT`` endpoint (``tls/[::1]:7447`` → ``::1``); ValueError for any other."""
    scheme, sep, address = endpoint.partition("/")
    host, colon, port = address.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if scheme != "tls" or not sep or not colon or not host or not port.isdigit():
        raise ValueError(f"router endpoint {endpoint!r}: a secured field's routers listen on TLS, "
                         f"written tls/HOST:PORT (e.g. {DEFAULT_ROUTER})")
    return host


class _Authority:
    """This field's certificate authority: signs the router's and every role's certificate, then is forgotten."""

    def __init__(self) -> None:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes
        from cryptography.hazmat.primitives.asymmetric import ec

        self._x509, self._hashes, self._ec = x509, hashes, ec
        self._now = datetime.datetime.now(datetime.timezone.utc)
        self._key = ec.generate_private_key(ec.SECP256R1())
        name = self._name("racbot field authority")
        self.cert = self._build(name, self._key.public_key(), ca=True).sign(self._key, hashes.SHA256())

    def _name(self, common_name: str):
        from cryptography.x509.oid import NameOID

        return self._x509.Name([self._x509.NameAttribute(NameOID.COMMON_NAME, common_name)])

    def _build(self, subject, public_key, ca: bool):
        x509 = self._x509
        return (x509.CertificateBuilder().subject_name(subject)
                .issuer_name(subject if ca else self.cert.subject).public_key(public_key)
                .serial_number(x509.random_serial_number())
                .not_valid_before(self._now - datetime.timedelta(hours=1))  # clocks of a field's machines differ
                .not_valid_after(self._now + datetime.timedelta(days=CERT_DAYS))
                .add_extension(x509.BasicConstraints(ca=ca, path_length=0 if ca else None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=ca, crl_sign=ca,
                                             content_commitment=False, key_encipherment=False,
                                             data_encipherment=False, key_agreement=False, encipher_only=False,
                                             decipher_only=False), critical=True))

    def issue(self, common_name: str, hosts: Sequence[str] = ()) -> tuple[bytes, bytes]:
        """(certificate PEM, key PEM) for ``common_name``, valid as a TLS server for ``hosts`` too."""
        from cryptography.hazmat.primitives import serialization
        from cryptography.x509.oid import ExtendedKeyUsageOID

        x509 = self._x509
        key = self._ec.generate_private_key(self._ec.SECP256R1())
        names = []
        for host in dict.fromkeys(hosts or (common_name,)):
            try:
                names.append(x509.IPAddress(ipaddress.ip_address(host)))
            except ValueError:
                names.append(x509.DNSName(host))
        cert = (self._build(self._name(common_name), key.public_key(), ca=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH,
                                                      ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.SubjectAlternativeName(names), critical=False)
                .sign(self._key, self._hashes.SHA256()))
        return (cert.public_bytes(serialization.Encoding.PEM),
                key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption()))

    def pem(self) -> bytes:
        from cryptography.hazmat.primitives import serialization

        return self.cert.public_bytes(serialization.Encoding.PEM)


def _b64(pem: bytes) -> str:
    return base64.b64encode(pem).decode("ascii")


def _session(user: str, password: str, ca: bytes, cert: bytes, key: bytes, router: bool) -> dict:
    ends = ("listen", "connect") if router else ("connect",)
    tls = {"root_ca_certificate_base64": _b64(ca), "enable_mtls": True,
           **{f"{end}_certificate_base64": _b64(cert) for end in ends},
           **{f"{end}_private_key_base64": _b64(key) for end in ends}}
    return {"scouting": {"multicast": {"enabled": False}},
            "transport": {"shared_memory": {"enabled": False}, "link": {"tls": tls},
                          "auth": {"usrpwd": {"user": user, "password": password}}}}


def init(directory: str | Path, robots: Iterable[tuple[str, int]], prefix: str = "racbot",
         force: bool = False, routers: Sequence[str] = (DEFAULT_ROUTER,),
         team_routers: Mapping[str, str] | None = None) -> dict[str, Path]:
    """Write the credentials and one Zenoh config a role into ``directory``; ``{role: file}``.

    ``routers``: the ``tls/HOST:PORT`` endpoints the field's routers listen on (the field's own,
    and a mesh's other routers): every role connects to them in turn, the router's certificate
    names their hosts, and ``router.json5`` listens on the first.  ``team_routers``: ``{team:
    endpoint}`` for a team that runs a router of its own (``router-<team>.json5``, on the team's
    machine): that team's roles connect to it, it connects to the field's routers, and the field
    lets it pass on only what the team's own roles may.  Refuses (FileExistsError) to overwrite
    earlier credentials unless ``force``: the processes running with them would be locked out.
    """
    robots = sorted(set(robots))
    routers = list(dict.fromkeys(routers))
    team_routers = dict(team_routers or {})
    if not routers:
        raise ValueError(f"a secured field needs at least one router endpoint (e.g. {DEFAULT_ROUTER})")
    for team in team_routers:
        if team not in TEAMS:
            raise ValueError(f"team router {team!r}: a team is one of {', '.join(TEAMS)}")
    hosts = {ROUTER_USER: [router_host(r) for r in routers],
             **{f"{ROUTER_USER}-{team}": [router_host(end)] for team, end in team_routers.items()}}
    out = Path(directory).resolve()
    dictionary = out / "passwords.txt"
    if dictionary.exists() and not force:
        raise FileExistsError(f"{dictionary} exists: credentials were written there before (--force replaces "
                              f"them, and every process must then be started again with the new files)")
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o700)
    passwords = {user: secrets.token_urlsafe(18) for user in roles(robots, team_routers)}
    rules = access_control(Keys(prefix), robots, team_routers)
    authority = _Authority()
    files: dict[str, Path] = {}

    def write(path: Path, text: str) -> None:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.fchmod(fd, 0o600)  # the mode above applies to a new file only, not one --force rewrites
        with os.fdopen(fd, "w") as fh:
            fh.write(text)

    def passwords_file(name: str, users: Iterable[str]) -> str:
        write(out / name, "".join(f"{user}:{passwords[user]}\n" for user in users))
        return str(out / name)

    write(out / "ca.pem", authority.pem().decode("ascii"))
    team_of = {user: team for team in team_routers for user in team_roles(team, robots)}
    for user, pw in passwords.items():
        router = user in hosts
        cert, key = authority.issue(user, hosts=["localhost", "127.0.0.1", *hosts[user]] if router else ())
        conf = _session(user, pw, authority.pem(), cert, key, router=router)
        if user == ROUTER_USER:
            conf["listen"] = {"endpoints": routers[:1]}
            conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = passwords_file("passwords.txt", passwords)
            conf["access_control"] = rules
        elif router:  # a team's router: its team's passwords only, the field's rules
            team = user.removeprefix(f"{ROUTER_USER}-")
            conf["listen"] = {"endpoints": [team_routers[team]]}
            conf["connect"] = {"endpoints": routers}
            conf["transport"]["auth"]["usrpwd"]["dictionary_file"] = passwords_file(
                f"passwords-{team}.txt", team_roles(team, robots))
            conf["access_control"] = rules
        else:
            conf["connect"] = {"endpoints": [team_routers[team_of[user]]] if user in team_of else routers}
        files[user] = out / f"{user}.json5"
        write(files[user], json.dumps(conf, indent=2) + "\n")
    return files


def add_secure_args(sub) -> None:
    import argparse

    sc = sub.add_parser("secure", help="credentials and access rules for a field teams share (Zenoh auth + ACL)",
                        formatter_class=argparse.RawDescriptionHelpFormatter, epilog="""examples:
  racbot secure init field-secrets --robots blue:0-2,yellow:0-2
  racbot field --robots blue:0-2,yellow:0-2 --zenoh-config field-secrets/router.json5 --log-denials
  racbot robot --team blue --id 0,1,2 --zenoh-config field-secrets/robots-blue.json5
  racbot send blue/0 set-position 1 0 0 --zenoh-config field-secrets/blue.json5

across machines (SECURITY.md): every address a router listens on, a router a team
  racbot secure init /srv/racbot-secrets --router tls/192.168.1.10:7447 \\
      --team-router blue=tls/192.168.1.20:7447 --team-router yellow=tls/192.168.1.30:7447""")
    actions = sc.add_subparsers(dest="action", required=True)
    it = actions.add_parser("init", help="write credentials and one Zenoh config a role into DIR")
    it.add_argument("directory", metavar="DIR")
    it.add_argument("--robots", default=DEFAULT_ROBOTS, help=f"the field's robots (default {DEFAULT_ROBOTS})")
    it.add_argument("--prefix", default="racbot", help="the field's key prefix (default racbot)")
    it.add_argument("--router", action="append", metavar="ENDPOINT",
                    help=f"a tls/HOST:PORT endpoint a router of this field listens on, the field's first "
                         f"(default {DEFAULT_ROUTER}); repeat for a mesh's routers")
    it.add_argument("--team-router", action="append", metavar="TEAM=ENDPOINT", default=[],
                    help="a team's own router (racbot router on its machine) listening on tls/HOST:PORT: the "
                         "team's processes connect to it; repeat for the other team")
    it.add_argument("--force", action="store_true", help="replace credentials written there before")
    it.set_defaults(func=_init_command)


def _init_command(args) -> int:
    import sys

    try:
        robots = parse_robots(args.robots)
        team_routers = {}
        for spec in args.team_router:
            team, eq, endpoint = spec.partition("=")
            if not eq or team in team_routers:
                raise ValueError(f"--team-router {spec!r}: give TEAM=tls/HOST:PORT once a team "
                                 f"(e.g. blue=tls/192.168.1.20:7447)")
            team_routers[team] = endpoint
        files = init(args.directory, robots, prefix=args.prefix, force=args.force,
                     routers=args.router or (DEFAULT_ROUTER,), team_routers=team_routers)
    except (ValueError, FileExistsError, OSError) as exc:
        print(f"racbot secure: {exc}", file=sys.stderr)
        return 2
    uses = {ROUTER_USER: "racbot field (or a racbot router of the field's)", "field": "racbot field joining a router",
            **{f"{ROUTER_USER}-{team}": f"racbot router on {team}'s machine" for team in TEAMS},
            "referee": "racbot referee (and a viewer that may steer)", "viewer": "racbot view (watches only)",
            **{team: f"{team}'s strategy, racbot send to {team}'s robots" for team in TEAMS}}
    for user, path in files.items():
        use = uses.get(user) or (f"racbot robot --team {user.split('-')[1]} --id ..." if user.startswith("robots-")
                                 else f"racbot robot --team {user.split('-')[1]} --id {user.split('-')[2]}")
        print(f"{str(path):50s} {use}")
    print(f"each with --zenoh-config FILE; keep {files[ROUTER_USER].parent} private: it holds every password")
    return 0
