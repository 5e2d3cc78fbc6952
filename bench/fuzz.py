"""Fuzz campaign: malformed messages on every key a robot listens to, against running processes.

    .venv/bin/python bench/fuzz.py [--count 20000] [--seconds 120] [--seed 0] [--rate 2000] [--json]

Starts ``racbot field`` and ``racbot robot`` for blue/0, blue/1 and yellow/0 on a
free ``tcp/127.0.0.1`` port (``_probe.Fleet``, a local copy of
``tests/harness.py``'s start logic), then sends ``--count`` messages, seeded by
``--seed``, at ``--rate`` a second (0: as fast as they go), for at most
``--seconds``, over every key a robot listens to: ``robot/<team>/<id>/cmd/``
setPosition, setVelocity, halt and unknown names, ``team/<team>/cmd/halt``,
``cmd/halt``, ``vision/<camera>`` and ``robot/<team>/<id>/config`` queries.
Every ``--valid-every``-th message is a valid command (setPosition to an
in-field target, setVelocity with a short ttl, a halt of each scope); the
others are malformed: random bytes, truncated or trailing-garbage msgpack,
non-maps, wrong types, NaN/inf, huge numbers, nesting up to and past the
decoder's depth, strings and arrays up to and past the 1024-byte (commands,
config) and 16384-byte (vision) limits, duplicate and non-string keys, unknown
keys, wrong ``ver``, out-of-range values.  Every payload is built from
protocol.md with raw msgpack (hand-built bytes where msgpack cannot say it);
each carries an expectation: ``reject`` (protocol.md says it must be refused),
``any`` (legal, if odd) or ``valid``, and, where it has one, its own seq
(``SEQ_BASE`` + its index).  Vision frames only ever name robots that are not
on the field, so one wrongly accepted cannot move a robot's estimate.

Afterwards, per robot (a table; ``--json``: one JSON object on stdout):

- all sent: the campaign was not cut short by ``--seconds``;
- alive: its process still runs and its liveliness token is still declared
  (as a liveliness subscriber sees it; a liveliness query is asked too and
  shown); a dead robot's report names when its token went and the last
  messages sent to it;
- obeys: halt, then a setPosition answered ``arrived`` and within 1 cm in the
  field's ground truth;
- accounting: commands sent to it (directly, via its team, via all) against
  ``accepted``/``rejected`` events plus the ``dropped_commands`` counter of its
  state's ``loop`` map (a robot that both answers and counts a drop is not
  penalised: a message is accounted when sent <= answered + dropped);
  malformed vision frames against ``bad_frames`` + ``vision_dropped`` (the
  field's own frames dropped count there too, so this can only err towards
  passing); config queries against replies.  Counters that do not exist yet
  count as 0 and are shown as "-"; ``commands_received``, when it exists, is
  compared with what was sent;
- bad input accepted (a ``reject`` message answered ``accepted``, a malformed
  config set answered ``ok``), config changed by the campaign, events over the
  1024-byte limit;
- loop statistics (ticks, overruns, lateness_p99, tick_p99) before and after.

Exit 1 if any check fails, 2 if the fleet could not start.  Progress on stderr.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import random
import signal
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import msgpack
import zenoh

from _probe import PREFIX, Fleet, Probe, log, loop_figures, max_gap, speed_of

ROBOTS = (("blue", 0), ("blue", 1), ("yellow", 0))
COMMAND_LIMIT, FRAME_LIMIT = 1024, 16384
SEQ_BASE = 1_000_000           # message i carries seq SEQ_BASE + i where it carries one
CAMERAS = ("0", "7")           # 0 is the field's own camera key
FAKE_CAMERA = 7
ABSENT = [("blue", i) for i in range(10, 16)] + [("yellow", i) for i in range(10, 16)]
UNKNOWN_COMMANDS = ("jump", "dance", "SetPosition", "setposition", "halt_", "setVelocity2", "kick", "config",
                    "state", "h", "r\u00e9glage", "x" * 1100)
TOLERANCE_M = 0.01
ALLOWED = {"setPosition": ("x", "y", "h", "seq", "v_max", "ver"),
           "setVelocity": ("v", "angle", "seq", "ttl", "ver"), "halt": ("seq", "ver")}
NUMBERS = {"setPosition": ("x", "y", "h", "v_max"), "setVelocity": ("v", "angle", "ttl"), "halt": ()}
REQUIRED = {"setPosition": ("x", "y"), "setVelocity": ("v", "angle"), "halt": ()}
FRAME_FIELDS = ("frame", "camera", "t_capture", "t_sent", "robots")
NAN, INF = float("nan"), float("inf")
# a halt has no number fields, no required fields and nothing with a range: these apply to it
HALT_CATEGORIES = ("random", "truncated", "trailing", "non_map", "wrong_type", "non_finite", "huge_number", "deep",
                   "huge_size", "duplicate_keys", "unknown_key", "non_str_key", "wrong_ver")
COUNTERS = ("commands_received", "dropped_commands", "bad_frames", "vision_dropped", "config_queries")


# --- msgpack by hand ----------------------------------------------------------------

def mp(obj: Any) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def map_raw(pairs: Sequence[tuple[bytes, bytes]]) -> bytes:
    """A map of packed keys to packed values: duplicate and non-string keys, raw values and all."""
    n = len(pairs)
    head = bytes([0x80 | n]) if n < 16 else b"\xde" + n.to_bytes(2, "big")
    return head + b"".join(k + v for k, v in pairs)


def map_of(pairs: Sequence[tuple[Any, bytes]]) -> bytes:
    """A map of keys (packed here) to values already packed."""
    return map_raw([(mp(k), v) for k, v in pairs])


def items(d: dict) -> list[tuple[Any, bytes]]:
    return [(k, mp(v)) for k, v in d.items()]


def deep_list(depth: int) -> bytes:
    return b"\x91" * depth + b"\x01"


def deep_map(depth: int) -> bytes:
    return b"\x81\xa1a" * depth + b"\x01"


def sized(build: Callable[[int], bytes], total: int) -> bytes:
    """``build(n)`` with n chosen so the payload is ``total`` bytes (as near as headers allow)."""
    n = max(0, total - len(build(0)))
    out = build(n)
    for _ in range(4):
        diff = total - len(out)
        if diff == 0 or n + diff < 0:
            break
        n += diff
        out = build(n)
    return out


def decoded_map(data: bytes) -> dict | None:
    try:
        obj = msgpack.unpackb(data, raw=False, strict_map_key=True)
    except Exception:
        return None
    return obj if isinstance(obj, dict) else None


# --- the messages -----------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class Message:
    channel: str                 # "cmd", "vision", "config"
    key: str
    payload: bytes | None
    targets: tuple[str, ...]     # robots that must answer or count it
    route: str                   # direct, team, all, vision, config
    expect: str                  # reject, any, valid
    category: str
    seq: int | None = None       # the seq a robot can read, when it is this message's own


class Fuzzer:
    """Seeded messages for ``robots``: ``next(i)`` is message i of the campaign."""

    def __init__(self, seed: int, robots: Sequence[str], v_limit: float, x_limit: float, y_limit: float,
                 valid_every: int) -> None:
        self.rng = random.Random(seed)
        self.robots = list(robots)
        self.v_limit, self.x_limit, self.y_limit = v_limit, x_limit, y_limit
        self.valid_every = valid_every
        self.noop_set = {"limits.v_max_mps": v_limit}
        self._cmd_cats = [(getattr(self, f"_c_{c}"), c, w) for c, w in (
            ("random", 5), ("truncated", 5), ("trailing", 3), ("non_map", 4), ("wrong_type", 10),
            ("non_finite", 8), ("huge_number", 7), ("deep", 12), ("huge_size", 8), ("duplicate_keys", 6),
            ("unknown_key", 6), ("non_str_key", 4), ("wrong_ver", 8), ("out_of_range", 9), ("missing", 5))]
        self._channels = [("setPosition", 18), ("setVelocity", 18), ("halt", 10), ("unknown", 10), ("team", 8),
                          ("all", 4), ("vision", 20), ("config", 12)]

    # -- helpers ----------------------------------------------------------------------------
    def pick(self, weighted: Sequence[tuple]) -> tuple:
        return self.rng.choices(weighted, weights=[w[-1] for w in weighted])[0]

    def choice(self, seq: Sequence) -> Any:
        return seq[self.rng.randrange(len(seq))]

    def _target(self, robot: str) -> tuple[float, float]:
        side = -1.0 if robot.startswith("blue") else 1.0
        return side * self.rng.uniform(0.5, 3.5), self.rng.uniform(-2.5, 2.5)

    def base(self, name: str, robot: str | None, seq: int) -> dict:
        """A valid command of ``name`` for ``robot`` (in its half of the field, gentle)."""
        r = self.rng
        if name == "setPosition":
            x, y = self._target(robot or self.robots[0])
            cmd: dict = {"x": x, "y": y, "seq": seq}
            if r.random() < 0.5:
                cmd["h"] = r.uniform(-math.pi, math.pi)
            if r.random() < 0.3:
                cmd["v_max"] = r.uniform(0.3, self.v_limit)
            return cmd
        if name == "setVelocity":
            return {"v": r.uniform(-0.5, 0.5), "angle": r.uniform(-math.pi, math.pi), "ttl": r.uniform(0.1, 0.4),
                    "seq": seq}
        return {"seq": seq}

    # -- the campaign's i-th message ---------------------------------------------------------------
    def next(self, i: int) -> Message:
        seq = SEQ_BASE + i
        if self.valid_every and i % self.valid_every == self.valid_every - 1:
            return self.valid(seq)
        channel = self.pick(self._channels)[0]
        if channel == "vision":
            return self.vision(i)
        if channel == "config":
            return self.config()
        if channel in ("team", "all"):
            team = self.choice(("blue", "yellow"))
            key = f"{PREFIX}/team/{team}/cmd/halt" if channel == "team" else f"{PREFIX}/cmd/halt"
            targets = tuple(r for r in self.robots if channel == "all" or r.startswith(team + "/"))
            payload, rseq, expect, cat = self.command("halt", None, seq)
            return Message("cmd", key, payload, targets, channel, expect, cat, rseq)
        robot = self.choice(self.robots)
        if channel == "unknown":
            name = self.choice(UNKNOWN_COMMANDS)
            payload, rseq, _, cat = self.command(self.choice(tuple(ALLOWED)), robot, seq)
            return Message("cmd", f"{PREFIX}/robot/{robot}/cmd/{name}", payload, (robot,), "direct", "reject",
                           f"unknown_command/{cat}", rseq)
        payload, rseq, expect, cat = self.command(channel, robot, seq)
        return Message("cmd", f"{PREFIX}/robot/{robot}/cmd/{channel}", payload, (robot,), "direct", expect, cat, rseq)

    def valid(self, seq: int) -> Message:
        r = self.rng.random()
        robot = self.choice(self.robots)
        if r < 0.90:
            name = "setPosition" if r < 0.45 else "setVelocity" if r < 0.75 else "halt"
            return Message("cmd", f"{PREFIX}/robot/{robot}/cmd/{name}", mp(self.base(name, robot, seq)), (robot,),
                           "direct", "valid", f"valid/{name}", seq)
        if r < 0.97:
            team = robot.split("/")[0]
            mates = tuple(x for x in self.robots if x.startswith(team + "/"))
            return Message("cmd", f"{PREFIX}/team/{team}/cmd/halt", mp({"seq": seq}), mates, "team", "valid",
                           "valid/halt", seq)
        return Message("cmd", f"{PREFIX}/cmd/halt", mp({"seq": seq}), tuple(self.robots), "all", "valid",
                       "valid/halt", seq)

    def command(self, name: str, robot: str | None, seq: int) -> tuple[bytes, int | None, str, str]:
        """(payload, the seq a robot can read, expectation, category) of a malformed ``name``."""
        cats = self._cmd_cats if name != "halt" else [c for c in self._cmd_cats if c[1] in HALT_CATEGORIES]
        make, cat, _ = self.pick(cats)
        payload, rseq, expect = make(name, self.base(name, robot, seq), seq)
        return payload, rseq, expect, cat

    # -- command categories: (name, a valid base, its seq) -> (payload, readable seq, expectation) --------
    def _classified(self, payload: bytes) -> tuple[bytes, None, str]:
        return payload, None, "any" if decoded_map(payload) is not None else "reject"

    def _c_random(self, name, base, seq):
        return self._classified(self.rng.randbytes(self.choice((0, 1, 2, 3, 8, 64, 500, 1023, 1024, 1025, 4000))))

    def _c_truncated(self, name, base, seq):
        data = mp(base)
        return self._classified(data[:self.rng.randrange(len(data))])

    def _c_trailing(self, name, base, seq):
        return self._classified(mp(base) + self.rng.randbytes(self.rng.randint(1, 8)))

    def _c_non_map(self, name, base, seq):
        value = self.choice(([1.0, 2.0], [], "halt", 0, -1, 1.5, None, True, b"\x81", msgpack.ExtType(1, b""),
                             [base], list(base.values())))
        return mp(value), None, "reject"

    def _c_wrong_type(self, name, base, seq):
        f = self.choice(ALLOWED[name])
        if f in ("seq", "ver"):
            value = self.choice((1.5, "7", [7], {"s": 7}, b"\x07", True, False, 7.0, msgpack.ExtType(2, b"q"), None))
        else:
            value = self.choice(("1.0", [1.0], {"a": 1.0}, b"\x01", True, False, msgpack.ExtType(3, b"xyz"),
                                 msgpack.Timestamp(0, 0), None))
        expect = "reject"
        if value is None and f not in REQUIRED[name]:
            expect = "any"  # nil for an optional field may fairly read as "absent"
        if f == "ver" and value is None:
            expect = "any"
        return mp({**base, f: value}), None if f == "seq" else seq, expect

    def _c_non_finite(self, name, base, seq):
        f = self.choice(NUMBERS[name] + ("seq", "ver"))
        raw = self.choice((mp(NAN), mp(INF), mp(-INF), b"\xca\x7f\xc0\x00\x00", b"\xca\x7f\x80\x00\x00",
                           b"\xcb\xff\xf8\x00\x00\x00\x00\x00\x00"))
        pairs = [(k, v) for k, v in items(base) if k != f] + [(f, raw)]
        return map_of(pairs), None if f == "seq" else seq, "reject"

    def _c_huge_number(self, name, base, seq):
        huge = (1e308, -1e308, 1.7976931348623157e308, 2**64 - 1, -2**63)
        options = {"setPosition": [("x", huge, "reject"), ("y", huge, "reject"), ("h", huge, "any"),
                                   ("v_max", (1e308, 2**64 - 1), "any")],
                   "setVelocity": [("v", huge, "reject"), ("angle", huge, "any"),
                                   ("ttl", (1e308, 2**64 - 1, 2**63), "reject"), ("ttl", (5e-324,), "any")],
                   "halt": [("ver", (2**64 - 1, -2**63, 2**32), "reject")]}[name]
        options.append(("seq", (2**64 - 1, -2**63, 2**63), "any"))
        f, values, expect = self.choice(options)
        return mp({**base, f: self.choice(values)}), None if f == "seq" else seq, expect

    def _c_deep(self, name, base, seq):
        f = self.choice(ALLOWED[name] + ("top", "z"))
        depth = self.choice((16, 100, 500, 900, 990, 1000, 1010, "fit", "fit", "fit", 2000, 10000, 100000))
        shape = deep_map if self.rng.random() < 0.25 else deep_list
        if f == "top":
            if depth == "fit":
                depth = COMMAND_LIMIT - 1
            return deep_list(depth), None, "reject"
        pairs = [(k, v) for k, v in items(base) if k != f]
        if depth == "fit":  # as deep as fits in exactly COMMAND_LIMIT bytes
            room = COMMAND_LIMIT - len(map_of(pairs + [(f, b"\x01")]))
            depth = room if shape is deep_list else room // 3
        return map_of(pairs + [(f, shape(depth))]), None if f == "seq" else seq, "reject"

    def _c_huge_size(self, name, base, seq):
        total = self.choice((600, 1000, 1023, 1024, 1024, 1025, 1100, 2048, 4096, 16384, 65536))
        f = self.choice(("pad", "pad") + ALLOWED[name])
        kind = self.choice(("str", "array", "bin"))
        fill = {"str": lambda n: "z" * n, "array": lambda n: [None] * n, "bin": lambda n: b"\x00" * n}[kind]
        payload = sized(lambda n: mp({**base, f: fill(n)}), total)
        return payload, None if f == "seq" else seq, "reject"

    def _c_duplicate_keys(self, name, base, seq):
        f = self.choice(("seq",) + REQUIRED[name])
        again = mp(base[f]) if f == "seq" else mp(self.base(name, None, seq)[f])
        return map_of(items(base) + [(f, again)]), seq, "reject"

    def _c_unknown_key(self, name, base, seq):
        k = self.choice(("z", "X", "Seq", "", "seq ", "t", "cmd", "q" * 300, "\u00fc", "\x00", "target"))
        return mp({**base, k: 1}), seq, "reject"

    def _c_non_str_key(self, name, base, seq):
        extra = self.choice(([(mp(1), mp(2))], [(mp(-1), mp(2))], [(mp(1.5), mp(2))], [(mp(None), mp(2))],
                             [(mp(True), mp(2))], [(mp(b"q"), mp(2))], [(mp(b"seq"), mp(seq))],
                             [(mp("zz"), mp(1)), (mp(b"qq"), mp(2))], [(b"\x91\x01", mp(1))]))
        return map_raw([(mp(k), v) for k, v in items(base)] + extra), seq, "reject"

    def _c_wrong_ver(self, name, base, seq):
        ver = self.choice((2, 0, -1, 3, 255, 2**32, 2**64 - 1, 1.0, 1.5, True, False, "1", [1], {"v": 1}, b"\x01"))
        return mp({**base, "ver": ver}), seq, "reject"

    def _c_out_of_range(self, name, base, seq):
        r = self.rng
        sign = self.choice((-1.0, 1.0))
        if name == "setPosition":
            which = self.choice(("x", "y", "xy", "v_max"))
            if which == "v_max":
                return mp({**base, "v_max": self.choice((0, 0.0, -1.0, -1e-9, -1e308))}), seq, "reject"
            cmd = dict(base)
            if "x" in which:
                cmd["x"] = sign * (self.x_limit + r.uniform(0.001, 50.0))
            if "y" in which:
                cmd["y"] = self.choice((-1.0, 1.0)) * (self.y_limit + r.uniform(0.001, 50.0))
            return mp(cmd), seq, "reject"
        if name == "setVelocity":
            if r.random() < 0.5:
                return mp({**base, "v": sign * (self.v_limit + r.uniform(0.01, 100.0))}), seq, "reject"
            return mp({**base, "ttl": self.choice((0, 0.0, -1, -1e-9, 5.0001, 5.5, 99, 99.0))}), seq, "reject"
        raise ValueError(f"no out-of-range {name}")

    def _c_missing(self, name, base, seq):
        drop = self.choice([(f,) for f in REQUIRED[name]] + [REQUIRED[name]])
        return mp({k: v for k, v in base.items() if k not in drop}), seq, "reject"

    # -- vision: every malformed frame must be counted (bad_frames or vision_dropped) ------------------
    def frame(self, i: int) -> dict:
        now = time.time()
        dets = [{"team": t, "id": rid, "x": self.rng.uniform(-4, 4), "y": self.rng.uniform(-3, 3),
                 "h": self.rng.uniform(-3, 3), "conf": 0.9} for t, rid in self.rng.sample(ABSENT, 3)]
        return {"frame": i, "camera": FAKE_CAMERA, "t_capture": now - 0.03, "t_sent": now, "robots": dets}

    def frame_of_size(self, fr: dict, total: int, over: bool) -> bytes:
        """``fr`` with detections of absent robots added: the largest under ``total`` bytes, or the first over."""
        dets = list(fr["robots"])
        data = mp(fr)
        while len(data) <= total:
            last = data
            t, rid = ABSENT[len(dets) % len(ABSENT)]
            dets.append({"team": t, "id": rid, "x": 0.5, "y": 0.5, "h": 0.0, "conf": 0.5})
            data = mp({**fr, "robots": dets})
        return data if over else last

    def vision(self, i: int) -> Message:
        key = f"{PREFIX}/vision/{self.choice(CAMERAS)}"
        payload, expect, cat = self._vision_payload(i)
        return Message("vision", key, payload, tuple(self.robots), "vision", expect, f"vision/{cat}")

    def _vision_payload(self, i: int) -> tuple[bytes, str, str]:
        r, fr = self.rng, self.frame(i)
        det = fr["robots"][0]
        cat = self.choice(("valid", "valid", "random", "truncated", "trailing", "non_map", "missing", "wrong_type",
                           "robots_item", "det_team", "det_id", "det_number", "det_missing", "unknown_key",
                           "wrong_ver", "deep", "deep", "huge_size", "huge_size", "duplicate_keys", "non_str_key"))
        if cat == "valid":
            if r.random() < 0.2:  # as large as fits under the limit, still a frame
                return self.frame_of_size(fr, FRAME_LIMIT, over=False), "any", cat
            return mp(fr), "any", cat
        if cat in ("random", "truncated", "trailing"):
            data = {"random": lambda: r.randbytes(self.choice((0, 1, 16, 500, 5000, 16384, 16385))),
                    "truncated": lambda: mp(fr)[:r.randrange(len(mp(fr)))],
                    "trailing": lambda: mp(fr) + r.randbytes(r.randint(1, 8))}[cat]()
            obj = decoded_map(data)
            return data, "any" if obj is not None and set(FRAME_FIELDS) <= set(obj) else "reject", cat
        if cat == "non_map":
            return mp(self.choice(([fr], list(fr.values()), "frame", 7, None, b"\x85"))), "reject", cat
        if cat == "missing":
            f = self.choice(FRAME_FIELDS)
            return mp({k: v for k, v in fr.items() if k != f}), "reject", cat
        if cat == "wrong_type":
            f = self.choice(FRAME_FIELDS)
            bad = {"robots": ({}, "r", 1, None, True)}.get(f, ("1", 1.5, None, True, [1], {"a": 1}))
            if f in ("t_capture", "t_sent"):
                bad = ("now", None, True, [1.0], NAN, INF)
            return mp({**fr, f: self.choice(bad)}), "reject", cat
        if cat == "robots_item":
            return mp({**fr, "robots": fr["robots"] + [self.choice((1, "x", [1], None, b"d"))]}), "reject", cat
        if cat == "det_team":
            det["team"] = self.choice(("red", "", 1, None, "BLUE", ["blue"]))
        elif cat == "det_id":
            det["id"] = self.choice((16, -1, 99, 1.5, "1", True, 2**64 - 1, None))
        elif cat == "det_number":
            f = self.choice(("x", "y", "h", "conf"))
            det[f] = self.choice((NAN, INF, -INF, "1", None, [1.0], True) + ((5.0, -1.0) if f == "conf" else ()))
        elif cat == "det_missing":
            del det[self.choice(("team", "id", "x", "y", "h"))]
        elif cat == "unknown_key":
            if r.random() < 0.5:
                fr["z"] = 1
            else:
                det["z"] = 1
        elif cat == "wrong_ver":
            fr["ver"] = self.choice((2, 0, 1.0, True, "1", -1))
        elif cat == "deep":
            f = self.choice(("robots", "frame", "camera", "top"))
            depth = self.choice((1000, 1010, 1023, 1024, 5000, FRAME_LIMIT - 200, 20000))
            if f == "top":
                return deep_list(depth), "reject", cat
            pairs = [(k, v) for k, v in items(fr) if k != f]
            return map_of(pairs + [(f, deep_list(depth))]), "reject", cat
        elif cat == "huge_size":
            total = self.choice((FRAME_LIMIT + 1, FRAME_LIMIT + 100, 20000, 70000))
            return self.frame_of_size(fr, total, over=True), "reject", cat
        elif cat == "duplicate_keys":
            f = self.choice(("frame", "robots", "t_capture"))
            return map_of(items(fr) + [(f, mp(fr[f]))]), "reject", cat
        elif cat == "non_str_key":
            return map_of(items(fr) + [(self.choice((1, None, b"robots")), mp(1))]), "reject", cat
        return mp(fr), "reject", cat

    # -- config queries: a malformed set must be answered ok=false ----------------------------------------
    def config(self) -> Message:
        robot = self.choice(self.robots)
        key = f"{PREFIX}/robot/{robot}/config"
        payload, expect, cat = self._config_payload()
        return Message("config", key, payload, (robot,), "config", expect, f"config/{cat}")

    def _config_payload(self) -> tuple[bytes | None, str, str]:
        r = self.rng
        cat = self.choice(("get", "get", "noop_set", "random", "truncated", "non_map", "set_shape", "unknown_key",
                           "not_runtime", "wrong_type", "non_finite", "out_of_range", "top_key", "wrong_ver",
                           "deep", "huge_size", "duplicate_keys"))
        good = {"set": dict(self.noop_set)}
        if cat == "get":
            return None, "valid", cat
        if cat == "noop_set":
            return mp(good), "valid", cat
        if cat in ("random", "truncated"):
            data = r.randbytes(self.choice((1, 2, 16, 300, 1025))) if cat == "random" else mp(good)[:r.randrange(
                len(mp(good)))]
            return data, "any" if decoded_map(data) is not None or not data else "reject", cat
        if cat == "non_map":
            return mp(self.choice(([good], "get", 1, None, True))), "reject", cat
        if cat == "set_shape":
            return mp({"set": self.choice(([1], "limits.v_max_mps", 1, None, {"limits": 1.0}, {"": 1.0}))}), \
                "reject", cat
        sets = {
            "unknown_key": ({"nosuch.key": 1.0}, {"limits.nosuch": 1.0}, {"limits.": 1.0}, {".v_max_mps": 1.0}),
            "not_runtime": ({"robot.mass_kg": 3.0}, {"estimator.gate_chi2": 9.0}, {"robot.encoder_counts_per_rev": 1}),
            "wrong_type": ({"limits.v_max_mps": "fast"}, {"limits.v_max_mps": [1.0]}, {"limits.v_max_mps": None},
                           {"limits.v_max_mps": {"a": 1}}, {"limits.v_max_mps": True}, {"tolerance.position_m": "x"}),
            "non_finite": ({"limits.v_max_mps": NAN}, {"tolerance.position_m": INF}, {"kinematic.k_x_ps": -INF}),
            "out_of_range": ({"limits.v_max_mps": -1.0}, {"limits.v_max_mps": 0.0}, {"limits.a_max_mps2": -3.0},
                             {"tolerance.position_m": -0.01}, {"limits.d_max_mps2": 0}),
        }
        if cat in sets:
            return mp({"set": self.choice(sets[cat])}), "reject", cat
        if cat == "top_key":
            return mp({**good, self.choice(("get", "z", "", "SET")): 1}), "reject", cat
        if cat == "wrong_ver":
            return mp({**good, "ver": self.choice((2, 1.0, True, "1"))}), "reject", cat
        if cat == "deep":
            depth = self.choice((900, 1000, 1010, "fit", 5000))
            if depth == "fit":
                depth = COMMAND_LIMIT - len(map_of([("set", b"\x01")]))
            return map_of([("set", deep_list(depth))]), "reject", cat
        if cat == "huge_size":
            total = self.choice((1025, 1100, 4096, 65536))
            return sized(lambda n: mp({"set": {"limits.v_max_mps": -1.0, "pad.pad": "z" * n}}), total), "reject", cat
        # duplicate keys, each value malformed: whichever wins, the set must be refused
        return map_of([("set", mp({"limits.v_max_mps": -1.0})), ("set", mp({"limits.v_max_mps": -2.0}))]), \
            "reject", cat


# --- the campaign ---------------------------------------------------------------------------

@dataclass
class Tally:
    """What was sent to one robot."""

    routes: Counter = field(default_factory=Counter)          # direct, team, all
    reject_seqs: dict[int, str] = field(default_factory=dict)  # seq -> category, for messages to be refused
    valid_seqs: set[int] = field(default_factory=set)
    vision_bad: int = 0
    vision_any: int = 0


class Query:
    """One config query in flight: its replies, counted by Zenoh callbacks."""

    def __init__(self, robot: str, expect: str, category: str) -> None:
        self.robot, self.expect, self.category = robot, expect, category
        self.ok_replies = self.err_replies = 0
        self.reply_ok: bool | None = None
        self.done = threading.Event()

    def on_reply(self, reply: zenoh.Reply) -> None:
        if reply.ok is None:
            self.err_replies += 1
            return
        self.ok_replies += 1
        try:
            self.reply_ok = bool(msgpack.unpackb(reply.ok.payload.to_bytes()).get("ok"))
        except Exception:
            self.reply_ok = None


def get_config(probe: Probe, robot: str, timeout: float = 10.0) -> dict | None:
    try:
        for reply in probe.session.get(f"{PREFIX}/robot/{robot}/config", timeout=timeout):
            if reply.ok is not None:
                return dict(msgpack.unpackb(reply.ok.payload.to_bytes()).get("config", {}))
    except Exception:
        return None
    return None


def counters(state: dict | None) -> dict:
    return loop_figures((state or {}).get("loop"))


def delta(before: dict, after: dict, name: str) -> int | None:
    if after.get(name) is None:
        return None
    return int(after[name]) - int(before.get(name) or 0)


class Campaign:
    """The fuzz campaign against a running fleet, and the checks after it."""

    def __init__(self, fleet: Fleet, probe: Probe, args: argparse.Namespace) -> None:
        self.fleet, self.probe, self.args = fleet, probe, args
        self.robots = list(fleet.robots)
        self.tally = {r: Tally() for r in self.robots}
        self.queries: list[Query] = []
        self.categories: Counter = Counter()
        self.sent = 0
        self.sent_times: list[float] = []  # time.monotonic() of each message sent
        self.sent_log: list[Message] = []   # and the message

    def run(self) -> dict:
        a, probe = self.args, self.probe
        probe.wait_ready()
        self.config_before = {r: get_config(probe, r) for r in self.robots}
        cfg = self.config_before[self.robots[0]] or {}
        boundary = cfg.get("field.boundary_m", 0.3)
        fuzzer = Fuzzer(a.seed, self.robots, cfg.get("limits.v_max_mps", 2.0),
                        cfg.get("field.length_m", 9.0) / 2 + boundary, cfg.get("field.width_m", 6.0) / 2 + boundary,
                        a.valid_every)
        for key in self._keys():
            probe.publisher(key)
        t_before = time.monotonic()
        self.before = {r: probe.fresh_state(r, t_before, 5.0) for r in self.robots}
        self.start_event = len(probe.events)
        t0 = time.monotonic()
        self._send(fuzzer, t0)
        self.send_s = time.monotonic() - t0
        log("fuzz", f"sent {self.sent} in {self.send_s:.1f} s; settling")
        self._settle()
        self.end_event = len(probe.events)
        t_after = time.monotonic()
        self.after = {r: probe.fresh_state(r, t_after, 2.0) or probe.tracks[r].state for r in self.robots}
        self.window = (t0, t_after)
        self.config_after = {r: get_config(probe, r) if self.fleet.robots[r].alive() else None for r in self.robots}
        log("fuzz", "checking that every robot obeys a setPosition")
        obeyed = self._obey()
        return self._result(obeyed)

    def _keys(self) -> list[str]:
        keys = [f"{PREFIX}/robot/{r}/cmd/{n}" for r in self.robots for n in tuple(ALLOWED) + UNKNOWN_COMMANDS]
        keys += [f"{PREFIX}/team/{t}/cmd/halt" for t in ("blue", "yellow")] + [f"{PREFIX}/cmd/halt"]
        return keys + [f"{PREFIX}/vision/{c}" for c in CAMERAS]

    def _send(self, fuzzer: Fuzzer, t0: float) -> None:
        a, pause = self.args, threading.Event()
        next_log = t0 + 2.0
        for i in range(a.count):
            now = time.monotonic()
            if now - t0 > a.seconds:
                log("fuzz", f"--seconds {a.seconds} reached after {i} messages")
                break
            if a.rate > 0 and t0 + i / a.rate - now > 0.001:
                pause.wait(t0 + i / a.rate - now)
            msg = fuzzer.next(i)
            self._send_one(msg)
            self.sent += 1
            self.sent_times.append(time.monotonic())
            self.sent_log.append(msg)
            if now > next_log:
                next_log = now + 2.0
                alive = sum(p.alive() for p in self.fleet.robots.values())
                log("fuzz", f"{i + 1}/{a.count} sent ({(i + 1) / (now - t0):.0f}/s), "
                            f"robot processes alive {alive}/{len(self.robots)}")

    def _send_one(self, msg: Message) -> None:
        self.categories[msg.category] += 1
        if msg.channel == "config":
            q = Query(msg.targets[0], msg.expect, msg.category)
            self.queries.append(q)
            self.probe.session.get(msg.key, zenoh.handlers.Callback(q.on_reply, q.done.set),
                                   payload=msg.payload, timeout=self.args.query_timeout)
            return
        for r in msg.targets:
            t = self.tally[r]
            if msg.channel == "vision":
                if msg.expect == "reject":
                    t.vision_bad += 1
                else:
                    t.vision_any += 1
                continue
            t.routes[msg.route] += 1
            if msg.seq is not None and msg.expect == "reject":
                t.reject_seqs[msg.seq] = msg.category
            elif msg.seq is not None and msg.expect == "valid":
                t.valid_seqs.add(msg.seq)
        self.probe.put(msg.key, msg.payload or b"")

    def _progress(self) -> tuple:
        tracks = self.probe.tracks.values()
        return (self.probe.n_events, sum(q.done.is_set() for q in self.queries),
                tuple(tuple(counters(t.state)[k] for k in COUNTERS) for t in tracks))

    def _settle(self) -> None:
        """Until every robot accounted for everything, or nothing moved for --quiet s (at most --settle s)."""
        a, pause = self.args, threading.Event()
        end = time.monotonic() + a.settle
        last, last_change = self._progress(), time.monotonic()
        while time.monotonic() < end:
            pause.wait(0.1)
            now, progress = time.monotonic(), self._progress()
            if progress != last:
                last, last_change = progress, now
            queries_done = all(q.done.is_set() for q in self.queries)
            if queries_done and self._all_accounted():
                return
            if now - last_change > a.quiet:
                return

    def _answers(self, robot: str, events: Sequence) -> Counter:
        return Counter(e.kind for e in events if e.robot == robot and e.kind in ("accepted", "rejected"))

    def _all_accounted(self) -> bool:
        events = self.probe.events[self.start_event:]
        for r in self.robots:
            before, now = counters(self.before[r]), counters(self.probe.tracks[r].state)
            answered = sum(self._answers(r, events).values())
            dropped = delta(before, now, "dropped_commands") or 0
            if answered + dropped < sum(self.tally[r].routes.values()):
                return False
        return True

    # -- does every robot still obey? ----------------------------------------------------------------------
    def _obey(self) -> dict[str, dict]:
        probe, a = self.probe, self.args
        out = {r: {"obeyed": False, "error_m": None, "reason": ""} for r in self.robots}
        live = [r for r in self.robots if self.fleet.robots[r].alive()]
        for r in set(self.robots) - set(live):
            out[r]["reason"] = "process dead"
        start = len(probe.events)
        halts = {r: 2_000_000 + k for k, r in enumerate(live)}
        for r in live:
            probe.put(f"{PREFIX}/robot/{r}/cmd/halt", mp({"seq": halts[r]}))
        for r in list(live):
            tr = probe.tracks[r]
            acc = probe.wait_event(r, "accepted", halts[r], start, a.answer_timeout)
            if acc is None:
                out[r]["reason"] = "halt not accepted"
                live.remove(r)
            elif not probe.wait(lambda: tr.state_t > acc.t and (tr.state or {}).get("mode") == "halted",
                                a.answer_timeout):
                out[r]["reason"] = f"not halted (mode {(tr.state or {}).get('mode')})"
                live.remove(r)
        targets = {}
        for r in live:
            team = r.split("/")[0]
            mates = [x for x in self.robots if x.startswith(team + "/")]
            y = (mates.index(r) - (len(mates) - 1) / 2) * 0.8
            targets[r] = ((-1.2 if team == "blue" else 1.2), y, 2_000_100 + len(targets))
            x, y, seq = targets[r]
            probe.put(f"{PREFIX}/robot/{r}/cmd/setPosition", mp({"x": x, "y": y, "seq": seq}))
        for r, (x, y, seq) in targets.items():
            tr = probe.tracks[r]
            if probe.wait_event(r, "accepted", seq, start, a.answer_timeout) is None:
                out[r]["reason"] = "setPosition not accepted"
                continue
            arrived = probe.wait_event(r, "arrived", seq, start, a.arrive_timeout)
            if arrived is None:
                out[r]["reason"] = f"no 'arrived' within {a.arrive_timeout} s"
            t_arrived = arrived.t if arrived else time.monotonic()
            probe.wait(lambda: tr.truth_t > t_arrived and speed_of(tr.truth) < 0.01, a.answer_timeout)
            px, py = tr.truth["pose"][0], tr.truth["pose"][1]
            err = math.hypot(px - x, py - y)
            out[r]["error_m"] = err
            out[r]["obeyed"] = arrived is not None and err < TOLERANCE_M
            if arrived is not None and not out[r]["obeyed"]:
                out[r]["reason"] = f"{err * 100:.2f} cm from the target in ground truth"
        return out

    # -- the results -----------------------------------------------------------------------------------
    def _during(self, robot: str) -> dict:
        t0, t1 = self.window
        tr = self.probe.tracks[robot]
        with self.probe.cond:  # the callbacks append to these deques
            times = [t for t in tr.state_times if t0 <= t <= t1]
            late = [lp["lateness_p99"] for t, lp in tr.loops if t0 <= t <= t1 and lp.get("lateness_p99") is not None]
        return {"state_rate_hz": (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else None,
                "state_gap_max_s": max_gap(times) if len(times) > 1 else None,
                "lateness_p99_max": max(late) if late else None}

    def _suspects(self, robot: str, n: int) -> list[str]:
        """The last commands to ``robot`` sent before its token went: what may have killed it."""
        mine = [m for m in self.sent_log[max(0, n - 200):n] if robot in m.targets and m.channel != "config"]
        return [f"{m.category} on {m.key.removeprefix(PREFIX + '/')[:60]} ({len(m.payload or b'')} bytes)"
                for m in mine[-5:]]

    def _result(self, obeyed: dict[str, dict]) -> dict:
        events = self.probe.events[self.start_event:self.end_event]
        robots: dict[str, dict] = {}
        for r in self.robots:
            proc, tr, t = self.fleet.robots[r], self.probe.tracks[r], self.tally[r]
            process = proc.alive()
            # The liveliness subscriber sees every declaration and withdrawal: it decides.  A liveliness
            # query is asked too and shown; on a loaded machine it was seen to find nothing (3 tries)
            # while the token stood.
            token = bool(tr.alive)
            queried, tries = self.probe.token_query(r) if process else (False, [])
            before, after = counters(self.before[r]), counters(self.after[r])
            d = {name: delta(before, after, name) for name in COUNTERS}
            answers = self._answers(r, events)
            sent = sum(t.routes.values())
            answered = sum(answers.values())
            mine = [e for e in events if e.robot == r and e.kind in ("accepted", "rejected") and isinstance(e.seq, int)]
            bad_accepted = Counter(t.reject_seqs[e.seq] for e in mine
                                   if e.kind == "accepted" and e.seq in t.reject_seqs)
            valid_answered = len({e.seq for e in mine if e.seq in t.valid_seqs})
            vision_counted = (d["bad_frames"] or 0) + (d["vision_dropped"] or 0)
            qs = [q for q in self.queries if q.robot == r]
            config_bad_ok = Counter(q.category for q in qs if q.expect == "reject" and q.reply_ok)
            before_cfg, after_cfg = self.config_before[r] or {}, self.config_after[r]
            changed = sorted(k for k in set(before_cfg) | set(after_cfg or {})
                             if after_cfg is not None and before_cfg.get(k) != after_cfg.get(k))
            lost = tr.token_lost_t
            robots[r] = {
                "alive": process and token, "process": process, "token": token,
                "token_queried": queried, "token_query_tries": tries,
                "exit_code": proc.proc.returncode, "last_words": "" if process else proc.last_words(),
                "token_lost_after_s": None if lost is None else lost - self.window[0],
                "token_lost_after_messages": None if lost is None else bisect.bisect(self.sent_times, lost),
                "suspects": [] if lost is None else self._suspects(r, bisect.bisect(self.sent_times, lost)),
                **{f"obey_{k}": v for k, v in obeyed[r].items()},
                "sent": {**{k: t.routes.get(k, 0) for k in ("direct", "team", "all")}, "total": sent},
                "answered": {"accepted": answers["accepted"], "rejected": answers["rejected"], "total": answered},
                "counters": d,
                "unaccounted": max(0, sent - answered - (d["dropped_commands"] or 0)),
                "over_answered": max(0, answered - sent),
                "bad_accepted": sum(bad_accepted.values()), "bad_accepted_categories": dict(bad_accepted.most_common()),
                "valid": {"sent": len(t.valid_seqs), "answered": valid_answered},
                "vision": {"bad_sent": t.vision_bad, "counted": vision_counted,
                           "unaccounted": max(0, t.vision_bad - vision_counted), "valid_sent": t.vision_any},
                "config": {"sent": len(qs), "replied": sum(q.ok_replies + q.err_replies > 0 for q in qs),
                           "errors": sum(q.err_replies for q in qs),
                           "bad_ok": sum(config_bad_ok.values()), "bad_ok_categories": dict(config_bad_ok),
                           "changed": None if after_cfg is None
                           else {k: [before_cfg.get(k), after_cfg.get(k)] for k in changed}},
                "events": {"max_bytes": tr.max_event_bytes, "over_limit": tr.events_over_limit,
                           "undecodable": tr.bad_payloads},
                "loop_before": counters(self.before[r]), "loop_after": after, "during": self._during(r),
            }
        rs = robots.values()
        checks = {
            "all_sent": self.sent == self.args.count,
            "alive": all(x["alive"] for x in rs),
            "obeys": all(x["obey_obeyed"] for x in rs),
            "commands_accounted": all(x["unaccounted"] == 0 and x["over_answered"] == 0 for x in rs),
            "vision_accounted": all(x["vision"]["unaccounted"] == 0 for x in rs),
            "config_answered": all(x["config"]["replied"] == x["config"]["sent"] for x in rs),
            "bad_input_refused": all(x["bad_accepted"] == 0 and x["config"]["bad_ok"] == 0 for x in rs),
            "config_unchanged": all(not x["config"]["changed"] for x in rs),  # None: not readable (robot dead)
            "events_within_limit": all(x["events"]["over_limit"] == 0 for x in rs),
        }
        return {"count": self.args.count, "sent": self.sent, "send_s": self.send_s,
                "rate_per_s": self.sent / self.send_s if self.send_s > 0 else None, "seed": self.args.seed,
                "valid_every": self.args.valid_every, "robots": robots, "checks": checks, "ok": all(checks.values()),
                "categories": dict(sorted(self.categories.items()))}


# --- the report -------------------------------------------------------------------------------

def _n(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v * 1e3:.2f}" if abs(v) < 10 else f"{v:.0f}"
    return str(v)


def print_table(res: dict, out=sys.stdout) -> None:
    p = lambda s="": print(s, file=out)  # noqa: E731
    p(f"fuzz campaign: {res['sent']} messages (of {res['count']}) in {res['send_s']:.1f} s "
      f"({res['rate_per_s'] or 0:.0f}/s), seed {res['seed']}, every {res['valid_every']}th valid")
    p()
    p(f"{'robot':9} {'alive':>6} {'token':>6} {'obeys':>6} {'err cm':>7} | {'sent':>6} {'dir':>5} {'team':>5} "
      f"{'all':>5} | {'acc':>5} {'rej':>5} {'drop':>5} {'recv':>5} {'unacc':>6} {'bad ok':>6} | "
      f"{'vis bad':>7} {'counted':>7} | {'cfg q':>5} {'reply':>5} {'bad ok':>6} {'chg':>4} | {'ev>1KB':>6}")
    for r, x in res["robots"].items():
        err = x["obey_error_m"]
        p(f"{r:9} {str(x['process']):>6} {str(x['token']):>6} {str(x['obey_obeyed']):>6} "
          f"{'-' if err is None else f'{err * 100:.2f}':>7} | {x['sent']['total']:>6} {x['sent']['direct']:>5} "
          f"{x['sent']['team']:>5} {x['sent']['all']:>5} | {x['answered']['accepted']:>5} "
          f"{x['answered']['rejected']:>5} {_n(x['counters']['dropped_commands']):>5} "
          f"{_n(x['counters']['commands_received']):>5} {x['unaccounted']:>6} {x['bad_accepted']:>6} | "
          f"{x['vision']['bad_sent']:>7} {x['vision']['counted']:>7} | {x['config']['sent']:>5} "
          f"{x['config']['replied']:>5} {x['config']['bad_ok']:>6} "
          f"{'-' if x['config']['changed'] is None else len(x['config']['changed']):>4} | "
          f"{x['events']['over_limit']:>6}")
    p()
    p("loop statistics (state 'loop' map; times in ms): before -> after, and the worst seen during the campaign")
    p(f"{'robot':9} {'ticks':>15} {'overruns':>11} {'lateness_p99':>15} {'tick_p99':>13} | "
      f"{'late p99 max':>12} {'state Hz':>8} {'gap max':>8}")
    for r, x in res["robots"].items():
        b, a, d = x["loop_before"], x["loop_after"], x["during"]
        p(f"{r:9} {_n(b['ticks']):>7}>{_n(a['ticks']):<7} {_n(b['overruns']):>5}>{_n(a['overruns']):<5} "
          f"{_n(b['lateness_p99']):>7}>{_n(a['lateness_p99']):<7} {_n(b['tick_p99']):>6}>{_n(a['tick_p99']):<6} | "
          f"{_n(d['lateness_p99_max']):>12} {d['state_rate_hz'] or 0:>8.1f} {_n(d['state_gap_max_s']):>8}")
    p()
    for r, x in res["robots"].items():
        notes = []
        if not x["process"]:
            notes.append(f"died (exit {x['exit_code']}): {x['last_words']}")
        if x["process"] and not x["token"]:
            notes.append("process runs but its liveliness token is withdrawn")
        if x["token"] and not x["token_queried"]:
            notes.append(f"token held, but a liveliness query did not find it ({'; '.join(x['token_query_tries'])})")
        if x["vision"]["unaccounted"]:
            notes.append(f"{x['vision']['unaccounted']} malformed vision frames neither counted bad nor dropped "
                         "(decoded as valid, or dropped uncounted)")
        if x["token_lost_after_s"] is not None:
            notes.append(f"liveliness token lost {x['token_lost_after_s']:.2f} s into the campaign, "
                         f"after {x['token_lost_after_messages']} messages; the last sent to it: "
                         + "; ".join(x["suspects"]))
        if x["obey_reason"]:
            notes.append(f"obey: {x['obey_reason']}")
        if x["bad_accepted_categories"]:
            notes.append(f"malformed commands accepted: {x['bad_accepted_categories']}")
        if x["config"]["bad_ok_categories"]:
            notes.append(f"malformed config sets answered ok: {x['config']['bad_ok_categories']}")
        if x["config"]["changed"]:
            notes.append(f"config changed: {x['config']['changed']}")
        if x["events"]["over_limit"]:
            notes.append(f"{x['events']['over_limit']} events over 1024 bytes (largest {x['events']['max_bytes']})")
        received = x["counters"]["commands_received"]
        if received is not None and received != x["sent"]["total"]:
            notes.append(f"commands_received {received} != {x['sent']['total']} sent")
        absent = [k for k, v in x["counters"].items() if v is None]
        if absent:
            notes.append(f"counters not in its state: {', '.join(absent)}")
        for note in notes:
            p(f"{r}: {note}")
    p()
    p("checks: " + ", ".join(f"{k} {'PASS' if v else 'FAIL'}" for k, v in res["checks"].items()))
    p("RESULT: " + ("PASS" if res["ok"] else "FAIL"))


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--count", type=int, default=20000, help="messages to send (default 20000)")
    p.add_argument("--seconds", type=float, default=120.0,
                   help="stop sending after this long; a campaign cut short fails (default 120)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the messages (default 0)")
    p.add_argument("--rate", type=float, default=2000.0, help="messages a second, 0: unpaced (default 2000)")
    p.add_argument("--valid-every", type=int, default=10, help="every Nth message is a valid command (default 10)")
    p.add_argument("--settle", type=float, default=20.0, help="at most this long for the answers (default 20 s)")
    p.add_argument("--quiet", type=float, default=3.0,
                   help="stop waiting for answers once nothing arrived for this long (default 3 s)")
    p.add_argument("--query-timeout", type=float, default=10.0, help="config query timeout (default 10 s)")
    p.add_argument("--answer-timeout", type=float, default=15.0, help="deadline of each answer checked (default 15 s)")
    p.add_argument("--arrive-timeout", type=float, default=30.0, help="deadline of the final arrival (default 30 s)")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object on stdout "
                                                       "(the table goes to stderr)")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)

    def stop(*_: object) -> None:
        raise SystemExit(3)  # unwinds through the finally blocks: every process is ended
    signal.signal(signal.SIGTERM, stop)
    try:
        fleet = Fleet(ROBOTS)
    except (TimeoutError, OSError) as exc:
        log("fuzz", f"the fleet did not start: {exc}")
        return 2
    try:
        log("fuzz", f"field and {len(fleet.robots)} robots on {fleet.endpoint}")
        probe = Probe(fleet.endpoint, list(fleet.robots))
        try:
            campaign = Campaign(fleet, probe, args)
            result = campaign.run()
        finally:
            probe.close()
    finally:
        fleet.close()
    print_table(result, sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(result, default=str))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
