"""The drawing: viser scene nodes and live time series for each vehicle's :class:`~sim.view.pose.ViewSample`.

World frame: the paper's inertial ENU (viser's +z is up, so ENU is drawn as it is: x east, y north);
body 0 in RFU. Per vehicle: body 0 (a plate and its three legs ^0 r_i), each TA as a disc and a
propeller in its frame ^I R_i with a thrust arrow of length ``ARROW_M_PER_N`` per newton, the desired
pose as a translucent ghost, the trail of the position, the desired thrust directions, and the stored
mission's waypoints and trajectory. Beside it: Psi_0 %, each u_i against its Eq. (46) bounds, the spin
rates and the position error, over the last ``window`` seconds.
"""

from __future__ import annotations

import contextlib

import numpy as np
import viser
import viser.transforms as vtf

from flightstack.model import ActuatorLimits, VehicleParams
from sim.view.pose import ViewHistory, ViewSample, limits_rows, ta_positions, thrust

__all__ = ["VehicleScene", "ViewServer", "FRAMES_NOTE"]

#: [m/N] thrust arrow length per newton: at hover (about 5.4 N per TA) about 0.3 m
ARROW_M_PER_N = 0.055
TA_COLOURS = ((220, 60, 60), (60, 170, 60), (60, 90, 220))
_FLAT = {"cast_shadow": False, "receive_shadow": False}
FRAMES_NOTE = ("**Frames**: inertial ENU (x east, y north, z up; grid 1 m), body 0 RFU "
               "(the paper's; MAVLink's NED/FRD only at the boundary)")


def _wxyz(R: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(np.asarray(R, float)).wxyz


def _finite(a) -> bool:
    return a is not None and bool(np.all(np.isfinite(a)))


class VehicleScene:
    """The scene nodes of one vehicle under ``/<name>``, created once, then moved per sample."""

    def __init__(self, server: viser.ViserServer, name: str, params: VehicleParams) -> None:
        self.server, self.name, self.params = server, name, params
        sc, root = server.scene, f"/{name}"
        legs = np.stack([np.zeros((3, 3)), params.r], axis=1)  # (3, 2, 3) in body 0
        self.body = sc.add_frame(f"{root}/body", axes_length=0.15, axes_radius=0.006)
        sc.add_box(f"{root}/body/plate", dimensions=(0.16, 0.16, 0.04), color=(90, 90, 100), **_FLAT)
        sc.add_line_segments(f"{root}/body/legs", points=legs, colors=(40, 40, 40), thickness=0.015)
        self.ghost = sc.add_frame(f"{root}/ghost", show_axes=False, visible=False)
        sc.add_box(f"{root}/ghost/plate", dimensions=(0.16, 0.16, 0.04), color=(255, 170, 0), opacity=0.35,
                   **_FLAT)
        sc.add_line_segments(f"{root}/ghost/legs", points=legs, colors=(255, 170, 0), thickness=0.01)
        self.tas = []
        for i in range(3):
            f = sc.add_frame(f"{root}/ta{i + 1}", show_axes=False)
            sc.add_cylinder(f"{root}/ta{i + 1}/disc", radius=0.11, height=0.004, color=TA_COLOURS[i],
                            opacity=0.35, **_FLAT)
            sc.add_cylinder(f"{root}/ta{i + 1}/motor", radius=0.018, height=0.04, color=(50, 50, 50),
                            **_FLAT)
            sc.add_box(f"{root}/ta{i + 1}/propeller", dimensions=(0.22, 0.02, 0.004), color=TA_COLOURS[i],
                       position=(0.0, 0.0, 0.022), **_FLAT)
            self.tas.append(f)
        # thrust as a thick segment and a ball at its tip (viser's arrows and point clouds do not render
        # in software WebGL here: the client drops its connection)
        colours = np.repeat(np.array(TA_COLOURS, np.uint8)[:, None], 2, axis=1)
        self.thrust = sc.add_line_segments(f"{root}/thrust", points=_up_segments(), colors=colours,
                                           thickness=0.012)
        self.tips = [sc.add_icosphere(f"{root}/thrust_tip{i + 1}", radius=0.02, color=TA_COLOURS[i], **_FLAT)
                     for i in range(3)]
        self.q_d = sc.add_line_segments(f"{root}/q_d", points=_up_segments(), colors=(255, 170, 0),
                                        thickness=0.004, visible=False)
        self.trail = sc.add_line_segments(f"{root}/trail", points=_up_segments(1), colors=(0, 150, 200),
                                          thickness=0.006)
        self.estimate = sc.add_icosphere(f"{root}/estimate", radius=0.025, color=(0, 150, 200), visible=False,
                                              **_FLAT)
        self.label = sc.add_label(f"{root}/label", text=name, position=(0.0, 0.0, 0.5))
        self.wps: list = []
        self.path = sc.add_line_segments(f"{root}/mission/trajectory", points=_up_segments(1),
                                         colors=(200, 0, 200), thickness=0.005, visible=False)

    def _atomic(self):
        return contextlib.nullcontext()

    def draw(self, s: ViewSample, stale_s: float, stale: bool) -> None:
        """Move the nodes to sample ``s``; ``stale``: no sample for ``stale_s`` wall seconds."""
        p = self.params
        with self._atomic():
            self.body.position, self.body.wxyz = s.x0, _wxyz(s.R0)
            pos = ta_positions(s.x0, s.R0, s.R_ta, p)
            for i, f in enumerate(self.tas):
                f.position, f.wxyz = pos[i], _wxyz(s.R_ta[i])
            f_i = thrust(s.spin, p)
            if _finite(f_i):
                tips = pos + (ARROW_M_PER_N * f_i)[:, None] * s.R_ta[:, :, 2]
                self.thrust.points = np.stack([pos, tips], axis=1).astype(np.float32)
                for i, tip in enumerate(self.tips):
                    tip.position = tips[i]
            if _finite(s.x_d) and _finite(s.R_d):
                self.ghost.position, self.ghost.wxyz = s.x_d, _wxyz(s.R_d)
                self.ghost.visible = True
            if _finite(s.q_d):
                self.q_d.points = np.stack([pos, pos + 0.25 * s.q_d], axis=1).astype(np.float32)
                self.q_d.visible = True
            if s.true_pose and _finite(s.x_est):
                self.estimate.position, self.estimate.visible = s.x_est, True
            state = f"STALE: no data for {stale_s:.1f} s" if stale else f"t = {s.t:.1f} s"
            self.label.text = f"{self.name}  {state}"
            self.label.position = s.x0 + np.array([0.0, 0.0, 0.45])

    def draw_trail(self, x: np.ndarray) -> None:
        x = x[np.all(np.isfinite(x), axis=1)]
        if len(x) >= 2:
            self.trail.points = np.stack([x[:-1], x[1:]], axis=1).astype(np.float32)

    def draw_mission(self, waypoints: np.ndarray, path: np.ndarray) -> None:
        for w in self.wps:
            w.remove()
        self.wps = [self.server.scene.add_icosphere(f"/{self.name}/mission/waypoint{k}", radius=0.04,
                                                    color=(200, 0, 200), position=x, **_FLAT)
                    for k, x in enumerate(waypoints[:100])]
        if len(path) >= 2:
            self.path.points = np.stack([path[:-1], path[1:]], axis=1).astype(np.float32)
            self.path.visible = True


def _up_segments(n: int = 3) -> np.ndarray:
    """n short vertical segments: a placeholder until the first sample (degenerate ones are not drawn)."""
    return np.repeat(np.array([[[0.0, 0.0, 0.0], [0.0, 0.0, 0.01]]], np.float32), n, axis=0)


def _series(label: str, colour: str, dash: tuple[float, ...] | None = None, scale: str = "y") -> dict:
    s: dict = {"label": label, "stroke": colour, "width": 1.5, "scale": scale}
    if dash:
        s["dash"] = dash
    return s


_TA_CSS = ("#dc3c3c", "#3caa3c", "#3c5adc")


class ViewServer:
    """The browser view: a viser server, one VehicleScene per vehicle, the side panel's notes and plots."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, params: VehicleParams | None = None,
                 limits: ActuatorLimits | None = None, title: str = "tricopter view") -> None:
        self.params = params or VehicleParams()
        self.limits = limits or ActuatorLimits()
        self.server = viser.ViserServer(host=host, port=port, label=title, verbose=False)
        self.server.gui.configure_theme(control_layout="fixed", control_width="large", show_logo=False,
                                        show_share_button=False)
        self.server.scene.set_up_direction("+z")
        # no environment map and no shadows: the browser renders in software where there is no GPU
        self.server.scene.configure_environment_map(hdri=None)
        self.server.scene.configure_default_lights(True, cast_shadow=False)
        self.server.scene.add_grid("/grid", width=20.0, height=20.0, cell_size=1.0, section_size=5.0)
        self.server.initial_camera.position = (1.6, -2.2, 1.9)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.8)
        g = self.server.gui
        g.add_markdown(FRAMES_NOTE)
        self.follow = g.add_checkbox("camera follows the vehicle", initial_value=True)
        self.status = g.add_markdown("waiting for a vehicle ...")
        self.vehicles: dict[str, VehicleScene] = {}
        self._plots: dict[str, viser.GuiUplotHandle] = {}
        self._make_plots()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}/"

    def vehicle(self, name: str) -> VehicleScene:
        if name not in self.vehicles:
            self.vehicles[name] = VehicleScene(self.server, name, self.params)
        return self.vehicles[name]

    def _make_plots(self) -> None:
        g, e = self.server.gui, np.zeros(2)
        lo_g, hi_g = limits_rows(self.limits)["gimbal"]
        lo_s, hi_s = limits_rows(self.limits)["spin"]
        specs = {
            "psi0": ("Psi_0 [% of 2]  (Eq. 35)", [_series("Psi_0", "#444")]),
            "gimbal": (f"gimbal torques u_i1, u_i2 [N m], bounds +/-{hi_g:g} (Eq. 46a)",
                       [s for i in range(3) for s in (_series(f"u{i + 1}1", _TA_CSS[i]),
                                                      _series(f"u{i + 1}2", _TA_CSS[i], (4, 3)))]
                       + [_series("bound", "#999", (2, 2)), _series("bound", "#999", (2, 2))]),
            "spin_u": (f"spin-motor torques u_i3 [N m], bounds [{lo_s:g}, {hi_s:g}] (Eq. 46b)",
                       [_series(f"u{i + 1}3", _TA_CSS[i]) for i in range(3)]
                       + [_series("bound", "#999", (2, 2)), _series("bound", "#999", (2, 2))]),
            "spin": ("spin rates w_i [rad/s]", [_series(f"w{i + 1}", _TA_CSS[i]) for i in range(3)]),
            "error": ("position error [m]", [_series("|x_d - x|", "#444"),
                                             _series("|x_est - x| (SITL truth only)", "#0096c8", (4, 3))]),
        }
        self._bounds = {"gimbal": (lo_g, hi_g), "spin_u": (lo_s, hi_s)}
        with g.add_folder("time series"):
            for key, (title, series) in specs.items():
                data = tuple(e for _ in range(len(series) + 1))
                scales = {"x": {"time": False, "auto": True}, "y": {"auto": True}}
                self._plots[key] = g.add_uplot(data=data, series=({"label": "t [s]"}, *series), title=title,
                                               scales=scales, legend={"show": True}, aspect=2.0)

    def _atomic(self):
        return contextlib.nullcontext()

    def draw_plots(self, t: np.ndarray, v: np.ndarray) -> None:
        """The time series of one vehicle (ViewHistory.ordered's t and values)."""
        if len(t) < 2:
            return
        step = max(1, len(t) // 300)  # at most about 300 points a series: what a side panel shows
        t, v = t[::step], v[::step]
        ones = np.ones_like(t)
        cols = {"psi0": [v[:, 0]],
                "gimbal": [v[:, 1], v[:, 2], v[:, 3], v[:, 4], v[:, 5], v[:, 6]],
                "spin_u": [v[:, 7], v[:, 8], v[:, 9]],
                "spin": [v[:, 10], v[:, 11], v[:, 12]],
                "error": [v[:, 13], v[:, 14]]}
        with self._atomic():
            for key, ys in cols.items():
                if key in self._bounds:
                    lo, hi = self._bounds[key]
                    ys = [*ys, lo * ones, hi * ones]
                # uPlot's scales break on NaN (the page then loses its connection): unknown values are 0
                self._plots[key].data = (t, *[np.nan_to_num(y, nan=0.0, posinf=0.0, neginf=0.0) for y in ys])

    def follow_vehicle(self, x: np.ndarray) -> None:
        """Point every browser's camera at x (ENU) while "camera follows the vehicle" is ticked; the camera
        keeps its place, so the vehicle stays in sight through a mission."""
        if not self.follow.value or not np.all(np.isfinite(x)):
            return
        for client in self.server.get_clients().values():
            client.camera.look_at = np.asarray(x, float)

    def close(self) -> None:
        self.server.stop()


def history() -> ViewHistory:
    return ViewHistory()
