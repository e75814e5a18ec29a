"""``swarm dashboard --foxglove``: the same telemetry for the Foxglove app, over foxglove-sdk's WebSocket server.

Topics (frame ``world``, z = 0):

- ``/scene`` (``foxglove.SceneUpdate``): entities ``robots`` (true positions, spheres in subgroup colours),
  ``measured`` (the noisy measurements, smaller and translucent), ``estimates`` (each robot's own estimate,
  when the telemetry carries them), ``uncertainty`` (flat cylinders: the ``scene.confidence`` ellipse of each
  robot's posterior covariance around its estimate, or, without estimates, of the sensor covariance around
  each measurement), ``targets``, ``obstacles`` (grey cylinders) and ``tree`` (the enforced edges, a line list);
- ``/metrics`` (JSON): the history row of the step (``state.ROW_KEYS``), the run status and the count of
  telemetry the dashboard dropped as malformed.

Open Foxglove, "Open connection", ``ws://127.0.0.1:<port>``; add a 3D panel (``/scene``) and a Plot panel
(``/metrics.safety_margin`` ...). ``foxglove-sdk`` is an optional dependency: ``FoxgloveUnavailable`` says how
to install it. Kept out: the web page (:mod:`.web`), Zenoh (:mod:`.service`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Final

from transport.messages import StepTelemetry

from .scene import SceneInfo, ellipse_axes, ellipse_axes_array

if TYPE_CHECKING:
    import foxglove
    from foxglove.channels import SceneUpdateChannel

__all__ = ["GROUP_RGB", "FoxgloveBridge", "FoxgloveUnavailable", "group_rgb"]

GROUP_RGB: Final[Mapping[str, tuple[float, float, float]]] = {
    "magenta": (0.84, 0.16, 0.78), "blue": (0.18, 0.42, 0.93), "red": (0.88, 0.22, 0.2),
    "green": (0.13, 0.62, 0.27), "orange": (0.95, 0.55, 0.1), "purple": (0.5, 0.3, 0.8),
    "cyan": (0.05, 0.65, 0.75), "yellow": (0.85, 0.7, 0.05), "brown": (0.55, 0.35, 0.2),
    "black": (0.15, 0.15, 0.15), "grey": (0.5, 0.5, 0.5), "gray": (0.5, 0.5, 0.5),
}
_FALLBACK: Final = ((0.84, 0.16, 0.78), (0.18, 0.42, 0.93), (0.88, 0.22, 0.2), (0.13, 0.62, 0.27),
                    (0.95, 0.55, 0.1), (0.5, 0.3, 0.8), (0.05, 0.65, 0.75), (0.55, 0.35, 0.2))
_METRICS_SCHEMA: Final = {"type": "object", "title": "declct.DashboardMetrics", "properties": {
    "step": {"type": "integer"}, "status": {"type": "string"}, "dropped_bad": {"type": "integer"}}}


class FoxgloveUnavailable(RuntimeError):
    """foxglove-sdk is not installed or its server could not start; the message says what to do."""


def group_rgb(group: int, names: tuple[str, ...]) -> tuple[float, float, float]:
    """The colour of subgroup ``group``: its name if the name is a colour, else a fixed palette."""
    name = names[group].lower() if 0 <= group < len(names) else ""
    return GROUP_RGB.get(name, _FALLBACK[group % len(_FALLBACK)])


class FoxgloveBridge:
    """A foxglove-sdk WebSocket server on its own ``Context``; ``publish`` logs one step, ``close`` stops it."""

    def __init__(self, scene: SceneInfo, host: str = "127.0.0.1", port: int = 8765) -> None:
        try:
            import foxglove
            from foxglove.channels import SceneUpdateChannel
        except ImportError:
            raise FoxgloveUnavailable("--foxglove needs foxglove-sdk: .venv/bin/pip install foxglove-sdk") from None
        self.scene = scene
        self._fg = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=f"declct {scene.namespace or ''}".strip(), host=host,
                                                 port=port, context=self._context)
        except RuntimeError as exc:  # the SDK raises "FoxgloveError: Failed to bind port: ..."
            raise FoxgloveUnavailable(f"could not start the Foxglove server on {host}:{port} ({exc}); "
                                      "pass --foxglove-port P") from None
        self._scene_ch: SceneUpdateChannel = SceneUpdateChannel("/scene", context=self._context)
        self._metrics_ch: foxglove.Channel = foxglove.Channel("/metrics", schema=_METRICS_SCHEMA,
                                                              context=self._context)
        self.published = 0

    @property
    def port(self) -> int:
        """The WebSocket port actually bound."""
        return int(self._server.port)

    def has_subscribers(self) -> bool:
        """True once a Foxglove client subscribed to ``/scene``."""
        return bool(self._scene_ch.has_sinks())

    def publish(self, msg: StepTelemetry, row: Mapping[str, Any], status: str, dropped_bad: int) -> None:
        """Log the scene and the metrics of one step."""
        self._scene_ch.log(self.scene_update(msg))
        self._metrics_ch.log({"step": msg.step, "status": status, "dropped_bad": dropped_bad,
                              **{k: v for k, v in row.items() if not k.startswith("_") and k not in ("seq", "step")}})
        self.published += 1

    def scene_update(self, msg: StepTelemetry) -> Any:
        """The ``foxglove.messages.SceneUpdate`` of one step."""
        m = self._fg.messages
        scene = self.scene
        names = scene.group_names
        d = scene.robot_diameter_m or 0.03
        flat = m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

        def color(g: int, a: float) -> Any:
            r, gr, b = group_rgb(g, names)
            return m.Color(r=r, g=gr, b=b, a=a)

        def pose(x: float, y: float, q: Any = flat) -> Any:
            return m.Pose(position=m.Vector3(x=float(x), y=float(y), z=0.0), orientation=q)

        def entity(eid: str, **primitives: Any) -> Any:
            return m.SceneEntity(frame_id="world", id=eid, **primitives)

        groups = list(msg.groups)
        robots = [m.SpherePrimitive(pose=pose(x, y), size=m.Vector3(x=d, y=d, z=d), color=color(g, 1.0))
                  for (x, y), g in zip(msg.truth.tolist(), groups, strict=True)]
        measured = [m.SpherePrimitive(pose=pose(x, y), size=m.Vector3(x=0.6 * d, y=0.6 * d, z=0.6 * d),
                                      color=color(g, 0.55))
                    for (x, y), g in zip(msg.measured.tolist(), groups, strict=True)]
        targets = [m.SpherePrimitive(pose=pose(x, y), size=m.Vector3(x=0.5 * d, y=0.5 * d, z=0.5 * d),
                                     color=color(g, 0.3))
                   for (x, y), g in zip(msg.targets.tolist(), groups, strict=True)]
        def ellipse(x: float, y: float, a: float, b: float, theta: float, g: int) -> Any:
            q = m.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))
            return m.CylinderPrimitive(pose=pose(x, y, q), size=m.Vector3(x=2 * a, y=2 * b, z=0.002),
                                       bottom_scale=1.0, top_scale=1.0, color=color(g, 0.15))

        ellipses = []
        estimates = []
        if msg.estimates is not None and msg.est_cov is not None:  # each robot's own posterior
            axes = ellipse_axes_array(msg.est_cov, scene.confidence).tolist()
            for (x, y), (a, b, theta), g in zip(msg.estimates.tolist(), axes, groups, strict=True):
                if math.isfinite(x) and math.isfinite(a):
                    ellipses.append(ellipse(x, y, a, b, theta, g))
                    estimates.append(m.SpherePrimitive(pose=pose(x, y), size=m.Vector3(x=0.6 * d, y=0.6 * d,
                                                                                       z=0.6 * d),
                                                       color=color(g, 0.8)))
        elif scene.sensor_cov is not None:  # the sensor covariance around each measurement
            a, b, theta = ellipse_axes(scene.sensor_cov, scene.confidence)
            ellipses = [ellipse(x, y, a, b, theta, g) for (x, y), g in zip(msg.measured.tolist(), groups, strict=True)]
        r = scene.obstacle_radius_m or 0.2
        obstacles = [m.CylinderPrimitive(pose=pose(x, y), size=m.Vector3(x=2 * r, y=2 * r, z=0.05), bottom_scale=1.0,
                                         top_scale=1.0, color=m.Color(r=0.45, g=0.47, b=0.5, a=0.6))
                     for x, y in scene.obstacles]
        truth = msg.truth.tolist()
        points = [m.Point3(x=truth[i][0], y=truth[i][1], z=0.0) for e in msg.edges for i in e]
        tree = [m.LinePrimitive(type=m.LinePrimitiveLineType.LineList, pose=pose(0.0, 0.0), thickness=0.006,
                                points=points, color=m.Color(r=0.15, g=0.17, b=0.2, a=0.9))] if points else []
        return m.SceneUpdate(entities=[
            entity("robots", spheres=robots), entity("measured", spheres=measured),
            entity("estimates", spheres=estimates),
            entity("uncertainty", cylinders=ellipses), entity("targets", spheres=targets),
            entity("obstacles", cylinders=obstacles), entity("tree", lines=tree)])

    def close(self) -> None:
        """Stop the WebSocket server."""
        self._server.stop()
