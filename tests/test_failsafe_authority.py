"""Only the commander decides a failsafe: over the AST of every module of flightstack, no module but
flightstack/commander requests a land, a return or a disarm on a condition, or raises a failsafe flag.

What is checked, precisely (``violations``):

- A *request* is a call of a method named ``land``, ``rtl``, ``disarm`` or ``request_disarm``
  (``x.land()``), such a bound method handed on for a later call (a value of a dict, list, tuple or set
  display, or a call argument: ``{3: v.land}[act]()``), or ``set_mode`` / ``request_mode(...,
  NavState.LAND | RTL)``.
- Its *guards* are the tests it depends on inside its function: every enclosing ``if`` / ``elif`` /
  ``while`` / conditional expression / ``match`` / comprehension ``if``, the earlier operands of an
  enclosing ``and`` / ``or``, and every earlier ``if`` in an enclosing block whose body ends in
  ``return``, ``continue`` or ``break`` (an early exit).
- A guard is a *condition* when it reads anything but the names in ``ALLOWED``: the commander's
  decided mode (what the navigator executes), the navigator's plan of the mode it flies (a return's
  legs, its landing delay, the trajectory's end), a mode's precondition (armed), and the content of a
  user's command (the MAVLink command's id and parameters, PX4's mode numbers). Reading the vehicle's
  state (position, the land detector, health, saturation, the clock against a timeout, a parameter's
  action) is a condition.
- Outside flightstack/commander, a request on a condition is a violation; so is any write to an
  attribute named ``failsafe``, setting an attribute ``nav`` to a NavState, and any call of
  ``set_failsafe`` / ``report_failsafe``, or of ``set_mode``: a mode is entered only through the
  commander's ``request_mode``, which decides.
  A VehicleApi facade method that forwards a user's command has no guard, so it passes.
- flightstack/hal is not scanned: its ESC and servo drivers' ``disarm`` stop their devices (the output
  stage following the commander's armed flag, or a dying I/O thread), they request nothing of the vehicle.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "flightstack"
REQUESTS = {"land", "rtl", "disarm", "request_disarm"}
MODES = {"LAND", "RTL"}
ALLOWED = {
    # the commander's decision: the mode it set, the failsafe mode it hands over
    "nav", "nav_state", "req", "NavState", "IDLE", "TAKEOFF", "HOLD", "OFFBOARD", "MISSION", "LAND", "RTL",
    "EMERGENCY",
    # a mode's precondition: a vehicle that is not armed flies no mode
    "armed",
    # the navigator's plan of the mode it flies (what follows a trajectory, the return's legs and delay)
    "after", "traj", "t_end", "t", "delay", "_rtl_legs", "_rtl_land_at", "land_now",
    # a user's command: the MAVLink command, its parameters, PX4's custom-mode numbers
    "cmd", "p", "R", "MAV", "_f", "base", "main", "sub", "px4", "MAIN", "SUB", "FLAG_CUSTOM",
}
SKIP = ("commander", "hal")


def _reads(expr: ast.AST) -> set[str]:
    """The names an expression reads: bare names, and the outermost attribute of each chain (a
    receiver such as ``self`` in ``self.after`` is not a read of its own)."""
    out: set[str] = set()

    def visit(n: ast.AST) -> None:
        if isinstance(n, ast.Attribute):
            out.add(n.attr)
            v = n.value
            while isinstance(v, ast.Attribute):
                v = v.value
            if not isinstance(v, ast.Name):
                visit(v)
            return
        if isinstance(n, ast.Name):
            out.add(n.id)
            return
        for ch in ast.iter_child_nodes(n):
            visit(ch)

    visit(expr)
    return {r for r in out if not r.startswith("MAV_CMD_")}


def _exits(body: list[ast.stmt]) -> bool:
    return bool(body) and isinstance(body[-1], (ast.Return, ast.Continue, ast.Break))


def _guards(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> list[ast.AST]:
    """The tests ``node`` depends on inside its function (see the module doc)."""
    tests: list[ast.AST] = []
    child, cur = node, parents.get(node)
    while cur is not None:
        if isinstance(cur, (ast.If, ast.While, ast.IfExp)) and child is not cur.test:
            tests.append(cur.test)
        elif isinstance(cur, ast.Match):
            tests.append(cur.subject)
        elif isinstance(cur, ast.comprehension):
            tests.extend(cur.ifs)
        elif isinstance(cur, ast.BoolOp):
            tests.extend(cur.values[: cur.values.index(child)])
        for field in ("body", "orelse", "finalbody"):
            block = getattr(cur, field, None)
            if isinstance(block, list) and child in block:
                for st in block[: block.index(child)]:
                    if isinstance(st, ast.If) and (_exits(st.body) or _exits(st.orelse)):
                        tests.append(st.test)
        if isinstance(cur, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            break
        child, cur = cur, parents.get(cur)
    return tests


def _requests(tree: ast.AST, parents: dict[ast.AST, ast.AST]):
    for n in ast.walk(tree):
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute):
            if n.func.attr in REQUESTS:
                yield n, n.func.attr
            elif n.func.attr in ("set_mode", "request_mode") and any(
                    isinstance(a, ast.Attribute) and a.attr in MODES for a in n.args):
                yield n, "set_mode"
        elif isinstance(n, ast.Attribute) and n.attr in REQUESTS and isinstance(n.ctx, ast.Load):
            up = parents.get(n)
            handed = isinstance(up, (ast.Dict, ast.List, ast.Tuple, ast.Set)) or (
                isinstance(up, ast.Call) and n in up.args)
            if handed:
                yield n, n.attr


def violations(source: str, name: str) -> list[str]:
    """Each failsafe decision ``source`` takes that only the commander may take (see module doc)."""
    tree = ast.parse(source)
    parents = {ch: p for p in ast.walk(tree) for ch in ast.iter_child_nodes(p)}
    out = []
    for node, what in _requests(tree, parents):
        for g in _guards(node, parents):
            bad = sorted(_reads(g) - ALLOWED)
            if bad:
                out.append(f"{name}:{node.lineno}: {what} on a condition reading {', '.join(bad)}")
                break
    for n in ast.walk(tree):
        targets = n.targets if isinstance(n, ast.Assign) else [n.target] if isinstance(
            n, (ast.AugAssign, ast.AnnAssign)) else []
        for tg in targets:
            # the failsafe flags, or the navigation state set to a mode (not a navigator kept as .nav)
            if isinstance(tg, ast.Attribute) and (tg.attr == "failsafe" or (
                    tg.attr == "nav" and "NavState" in _reads(n.value))):
                out.append(f"{name}:{n.lineno}: writes .{tg.attr}")
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute) and n.func.attr in (
                "set_failsafe", "report_failsafe", "set_mode"):
            out.append(f"{name}:{n.lineno}: {n.func.attr}")
    return out


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT)
        if rel.parts[0] not in SKIP:
            yield path, f"flightstack/{rel}"


def test_only_the_commander_decides_a_failsafe() -> None:
    found = [v for path, name in _modules() for v in violations(path.read_text(), name)]
    assert not found, "\n".join(found)


def test_the_scan_covers_the_stack_navigator_and_mavlink() -> None:
    names = {name for _, name in _modules()}
    for must in ("flightstack/runtime/stack.py", "flightstack/navigator/manager.py",
                 "flightstack/mavlink/bridge.py"):
        assert must in names


# the stack's own geofence and actuator-fault decisions as they were before the commander took them
OLD_STACK = '''
class FlightStack:
    def _failsafe_actions(self, t):
        c, nav, est = self.commander, self.navigator, self.est
        if not c.armed:
            return
        d = est.x0 - self.mission_store.geo.home_enu
        P = c.params
        out = math.hypot(d[0], d[1]) > P.GF_MAX_HOR_DIST or d[2] > P.GF_MAX_VER_DIST
        if out and c.land == LandState.IN_AIR and not c.failsafe & msg.Failsafe.GEOFENCE:
            c.failsafe |= msg.Failsafe.GEOFENCE
            c.say("Failsafe: geofence breached, returning")
            nav.rtl()

    def _actuator_faults(self):
        bits, text = self.hal.faults()
        new = bits & ~self._hal_faults
        if not new:
            return
        if c.armed and c.land == LandState.IN_AIR:
            self.navigator.land()
        elif c.armed:
            self.navigator.disarm(True)

    def land(self):
        return self.navigator.land()
'''

OLD_BRIDGE = '''
class Bridge:
    def _link_timer(self, now, tel):
        hb = self._gcs_hb
        if hb is None:
            return
        loss_t = float(self.vehicle.params["COM_DL_LOSS_T"])
        if now - hb > loss_t:
            act = int(self.vehicle.params["NAV_DLL_ACT"])
            if tel.armed and not tel.landed and act:
                ok, why = {1: self.vehicle.hold, 2: self.vehicle.rtl, 3: self.vehicle.land}[act]()

    def _offboard_timer(self, now, tel, of_last):
        if tel.nav_state != NavState.OFFBOARD or self._of_lost_announced:
            return
        if of_last is not None and now - of_last <= float(self.vehicle.params["COM_OF_LOSS_T"]):
            return
        self.vehicle.rtl()
'''


def test_the_check_catches_a_stack_or_a_bridge_that_decides_a_failsafe() -> None:
    """The old stack (geofence, actuator faults) and the old bridge timers are caught, by what they read;
    the facade's forwarding ``land`` is not."""
    v = violations(OLD_STACK, "stack")
    assert any("rtl on a condition" in s and "out" in s.split("reading")[1] for s in v), v
    assert any("writes .failsafe" in s for s in v), v
    assert any("land on a condition" in s for s in v), v
    assert any("disarm on a condition" in s for s in v), v
    assert len(v) == 4, v  # and nothing for the facade's land()
    b = violations(OLD_BRIDGE, "bridge")
    assert len(b) == 3, b  # the link timer's rtl and land, the offboard timer's rtl
    assert all("on a condition" in s for s in b), b
    # the offboard timer's rtl has no guard of its own: its early exits are the condition
    assert any("rtl on a condition" in s and "_of_lost_announced" in s for s in b), b


def test_a_users_command_and_the_navigators_plan_are_not_conditions() -> None:
    src = '''
def execute(self, m):
    cmd = int(m.command)
    if cmd == MAV.MAV_CMD_NAV_LAND:
        ok, why = V.land()
    elif cmd == MAV.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        ok, why = V.rtl()

def update(self, t):
    if self.traj is not None and t >= self.traj.t_end:
        if self.after == "land":
            self.land()

def follow(self):
    req = self.commander.take_request()
    if req == NavState.LAND and self.after != "landed":
        self.land()
'''
    assert violations(src, "ok") == []
