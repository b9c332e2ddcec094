"""A run as one self-contained HTML file: the robot's meshes animated in 3-D, task targets as markers.

The scene is meshcat's: pinocchio's ``MeshcatVisualizer`` loads the URDF's visual meshes into a
``meshcat.Visualizer``, a meshcat ``Animation`` holds one keyframe per decimated frame (each
geometry's placement ``oMg`` from ``pinocchio.updateGeometryPlacements``), and meshcat's viewer
(``main.min.js``, three.js) plays it. The file opens from disk with no server and no network.

What differs from meshcat's own ``Visualizer.static_html()``: that asks a running meshcat server
(ZMQ and a web server) for its scene and writes every mesh once per node, base64 inside an
asynchronous ``fetch`` per command. Here the visualizer's commands are recorded in-process
(:class:`RecordingWindow`), and every distinct mesh file is stored once and shared by all the
nodes, robots and frames that show it; commands are packed with msgpack (floats as float32),
gzipped and decoded in order by a few lines of JavaScript (``DecompressionStream``).

The page has meshcat's controls: *Animations > default* holds play, pause, reset, a time slider
and the time scale; playback runs in real time (a keyframe at the log's time ``t`` [s] plays at
``t`` s, whatever the duration; three.js interpolates between keyframes). ``page.html#t=1.5``
opens paused at t = 1.5 s. Once the scene is loaded the page sets ``window.qpwbc =
{ready, duration, seek(t)}``.
"""
from __future__ import annotations

import base64
import gzip
import hashlib
import html
import struct
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from .errors import QpwbcError
from .tasks import ComTask, FrameTask, OrientationTask, PositionTask

#: colours (RGBA) of the second, third ... robot of a comparison: translucent ghosts
GHOST_COLORS = ([0.25, 0.5, 1.0, 0.45], [1.0, 0.55, 0.1, 0.45], [0.3, 0.8, 0.3, 0.45])
TARGET_COLORS = (0xE0282E, 0x2862E0, 0xE08A28, 0x28A040)
#: a blob of at least this many bytes (a mesh file) is stored once and referenced
SHARED_BLOB_BYTES = 1024
BLOB, TEXT, COMMAND = 0, 1, 2    # record kinds of the packed scene
UINT8_ARRAY = 0x12               # meshcat's msgpack extension code for a Uint8Array


class RecordingWindow:
    """A meshcat window that keeps the lowered commands instead of sending them to a server."""

    def __init__(self):
        self.commands: list[dict] = []

    def send(self, command) -> None:
        """Record ``command.lower()`` (what meshcat would have sent over ZMQ)."""
        self.commands.append(command.lower())


def visual_model(robot) -> pin.GeometryModel:
    """The visual geometry of ``robot``: its URDF's ``<visual>`` meshes, or pinocchio's sample humanoid's."""
    if robot.urdf is None:
        if robot.name != "sample_humanoid":
            raise QpwbcError(f"robot '{robot.name}' was built in code and has no visual model", "robot")
        return pin.buildSampleGeometryModelHumanoid(robot.model)
    urdf = Path(robot.urdf).resolve()
    package_dirs = [str(p) for p in urdf.parents]   # package://x/... is looked up above the URDF
    try:
        return pin.buildGeomFromUrdf(robot.model, str(urdf), pin.GeometryType.VISUAL, package_dirs=package_dirs)
    except (RuntimeError, ValueError) as err:
        raise QpwbcError(f"cannot load the visual meshes of {urdf}: {err}", "robot") from None


def _set_camera(vis, position) -> None:
    """Camera at ``position`` (world, z up) looking at the origin (meshcat's camera node is y up)."""
    x, y, z = position
    vis["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])


def _markers(stack, model, data, t: float) -> dict:
    """World pose (4x4) of each task target at time ``t`` [s], by task name; needs frame placements in ``data``."""
    poses = {}
    for task in stack.tasks:
        if isinstance(task, FrameTask):
            pose = task.target_at(t).copy()
            if task.reference is not None:
                pose = data.oMf[model.getFrameId(task.reference)] * pose
            if isinstance(task, OrientationTask):      # a rotation only: show it at the frame
                pose.translation = data.oMf[model.getFrameId(task.frame)].translation
            poses[task.name] = pose.homogeneous
        elif isinstance(task, ComTask):
            poses[task.name] = pin.SE3(np.eye(3), task.target_at(t)).homogeneous
    return poses


def _add_marker_objects(vis, stack, prefix: str, color: int) -> None:
    """A sphere for each position target, a triad for each orientation target."""
    import meshcat.geometry as mg

    for task in stack.tasks:
        node = vis[f"{prefix}/targets/{task.name}"]
        frame = isinstance(task, FrameTask)
        if isinstance(task, ComTask) or (frame and not isinstance(task, OrientationTask)):
            node["sphere"].set_object(mg.Sphere(0.03), mg.MeshLambertMaterial(color=color, opacity=0.8, transparent=True))
        if frame and not isinstance(task, PositionTask):
            node["triad"].set_object(mg.triad(0.15))


def _pack(commands: list[dict]) -> bytes:
    """Records ``kind (u8), length (u32 LE), payload``: shared blobs first, then msgpack commands; gzipped.

    A blob is a mesh file: bytes (meshcat's Uint8Array extension, decoded in the page as a
    Uint8Array) or text (OBJ, Collada); a command refers to it as ``{"qpwbc_blob": index}``.
    """
    import umsgpack

    blobs: dict[str, int] = {}
    records: list[bytes] = []

    def share(value):
        if isinstance(value, dict):
            return {key: share(item) for key, item in value.items()}
        if isinstance(value, list):
            return [share(item) for item in value]
        if isinstance(value, umsgpack.Ext) and value.type == UINT8_ARRAY:   # meshcat's binary mesh files
            value = value.data
        if isinstance(value, (bytes, str)) and len(value) >= SHARED_BLOB_BYTES:
            raw = value.encode() if isinstance(value, str) else value
            key = hashlib.sha1(raw).hexdigest() + type(value).__name__
            if key not in blobs:
                blobs[key] = len(blobs)
                records.append(struct.pack("<BI", TEXT if isinstance(value, str) else BLOB, len(raw)) + raw)
            return {"qpwbc_blob": blobs[key]}
        return value

    packed = [umsgpack.packb(share(command), force_float_precision="single") for command in commands]
    records += [struct.pack("<BI", COMMAND, len(p)) + p for p in packed]
    return gzip.compress(b"".join(records), compresslevel=9, mtime=0)


_LOADER = """
(async () => {
  try {
    const packed = Uint8Array.from(atob(document.getElementById("qpwbc-scene").textContent.trim()), c => c.charCodeAt(0));
    const stream = new Blob([packed]).stream().pipeThrough(new DecompressionStream("gzip"));
    const bytes = new Uint8Array(await new Response(stream).arrayBuffer());
    const view = new DataView(bytes.buffer), blobs = [], text = new TextDecoder();
    const resolve = x => {
      if (Array.isArray(x)) return x.map(resolve);
      if (x && x.constructor === Object) {
        if ("qpwbc_blob" in x) return blobs[x.qpwbc_blob];
        for (const key in x) x[key] = resolve(x[key]);
      }
      return x;
    };
    const handle = viewer.handle_command.bind(viewer);
    viewer.handle_command = command => handle(resolve(command));
    for (let at = 0; at < bytes.length;) {
      const kind = bytes[at], length = view.getUint32(at + 1, true), body = bytes.slice(at + 5, at + 5 + length);
      at += 5 + length;
      if (kind === 0) blobs.push(body);
      else if (kind === 1) blobs.push(text.decode(body));
      else viewer.handle_command_bytearray(body);
    }
    viewer.gui.open();
    const animator = viewer.animator;
    const seek = t => { animator.pause(); animator.seek(t); animator.display_progress(t); };
    const start = /[#&]t=([0-9.eE+-]+)/.exec(location.hash);
    if (start) seek(parseFloat(start[1]));
    requestAnimationFrame(() => requestAnimationFrame(() => {
      window.qpwbc = {ready: true, duration: animator.duration, seek: seek};
    }));
  } catch (err) {
    console.error("qpwbc: cannot load the scene: " + err);
  }
})();
"""

_PAGE = """<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>
body {{margin: 0;}}
#meshcat-pane {{width: 100vw; height: 100vh; overflow: hidden;}}
#qpwbc-caption {{position: fixed; left: 10px; top: 8px; font: 13px sans-serif; color: #222;
  background: rgba(255, 255, 255, 0.75); padding: 4px 8px; border-radius: 4px; pointer-events: none;}}
</style></head>
<body>
<div id="meshcat-pane"></div>
<div id="qpwbc-caption">{caption}</div>
<script>{viewer_js}</script>
<script>var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));</script>
<script type="application/octet-stream" id="qpwbc-scene">{scene}</script>
<script>{loader}</script>
</body>
</html>
"""


def write_html(log, path, robot, stack=None, *, fps: float = 30.0, title: str = "", spacing: float = 1.2) -> dict:
    """Write the animation of ``log`` (a :class:`qpwbc.sim.Log`) to ``path``; returns what was written.

    ``log`` may be a mapping ``label -> Log`` (a comparison): the robots stand side by side,
    ``spacing`` [m] apart along the world y axis, the first in its own colours, the others as
    translucent ghosts, each with its own targets. ``stack`` (the controller's :class:`Stack`)
    gives the target markers. Keyframes are the logged steps decimated to about ``fps`` per
    second (``stride = round(1 / (fps dt))`` steps), plus the last step. Returns ``{"path",
    "bytes", "frames", "fps", "duration", "seconds"}`` (``seconds``: time spent writing).
    """
    import meshcat
    import meshcat.transformations as mtf
    from meshcat.animation import Animation
    from pinocchio.visualize import MeshcatVisualizer

    start = time.perf_counter()
    logs = dict(log) if isinstance(log, dict) else {robot.name: log}
    t = np.asarray(next(iter(logs.values())).t, dtype=float)
    if t.size == 0 or any(len(item.t) != t.size for item in logs.values()):
        raise QpwbcError("expected logs with at least one step, all of the same length", "log")
    if not fps > 0:
        raise QpwbcError(f"expected a positive frame rate, got {fps}", "fps")
    step = float(t[1] - t[0]) if t.size > 1 else 1.0
    stride = max(1, int(round(1.0 / (fps * step))))
    indices = sorted({*range(0, t.size, stride), t.size - 1})
    frame_rate = 1.0 / (stride * step)

    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    geometry = visual_model(robot)
    robots = []
    offsets = (np.arange(len(logs)) - (len(logs) - 1) / 2) * -spacing
    for i, (label, item) in enumerate(logs.items()):
        viz = MeshcatVisualizer(robot.model, None, geometry)
        viz.initViewer(viewer=vis)
        viz.loadViewerModel(rootNodeName=label, visual_color=GHOST_COLORS[(i - 1) % len(GHOST_COLORS)] if i else None)
        vis[label].set_transform(mtf.translation_matrix([0.0, offsets[i], 0.0]))
        for obj in geometry.geometryObjects:   # the mesh scale stays on the mesh; keyframes are rigid
            vis[f"{viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)}/<object>"].set_transform(
                np.diag([*obj.meshScale, 1.0]))
        if stack is not None:
            _add_marker_objects(vis, stack, label, TARGET_COLORS[i % len(TARGET_COLORS)])
        robots.append((label, viz, np.asarray(item.q)))

    animation = Animation(default_framerate=frame_rate)
    for k in indices:
        with animation.at_frame(vis, (t[k] - t[0]) / (stride * step)) as keyframe:
            for label, viz, q in robots:
                pin.forwardKinematics(viz.model, viz.data, q[k])
                pin.updateFramePlacements(viz.model, viz.data)
                pin.updateGeometryPlacements(viz.model, viz.data, viz.visual_model, viz.visual_data)
                for g, obj in enumerate(viz.visual_model.geometryObjects):
                    keyframe[viz.getViewerNodeName(obj, pin.GeometryType.VISUAL)].set_transform(
                        viz.visual_data.oMg[g].homogeneous)
                if stack is not None:
                    for name, pose in _markers(stack, viz.model, viz.data, t[k]).items():
                        keyframe[f"{label}/targets/{name}"].set_transform(pose)
    vis.set_animation(animation, play=True, repetitions=float("inf"))
    vis["/Grid"].set_property("visible", False)    # free space: there is no floor to show
    _set_camera(vis, (1.6 + 0.8 * spacing * (len(logs) - 1), -1.3 - spacing * (len(logs) - 1), 0.4))

    viewer_js = (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text()
    ghosts = ", ".join(f"{label}: translucent" for label in list(logs)[1:])
    caption = html.escape(f"{title or robot.name}" + (f" | {list(logs)[0]}: solid, {ghosts}" if len(logs) > 1 else "")
                          + " | spheres and triads: task targets | controls: Animations > default")
    page = _PAGE.format(title=html.escape(title or robot.name), caption=caption,
                        viewer_js=viewer_js.replace("</script", "<\\/script"),
                        scene=base64.b64encode(_pack(window.commands)).decode(), loader=_LOADER)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page)
    return {"path": str(path), "bytes": path.stat().st_size, "frames": len(indices), "fps": frame_rate,
            "duration": float(t[-1]), "seconds": time.perf_counter() - start}
