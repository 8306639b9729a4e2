"""Pictures of the physics plant: a PNG strip of MuJoCo frames of a run, the path drawn in.

``demo --physics --render out.png`` (``bash scripts/run --physics --render out.png``) writes
one after the live run: ``frames`` snapshots of the arm at evenly spaced times, the desired
path as red dots and the tip's measured trace so far in blue (covering the red it tracked).
Rendering is headless (``MUJOCO_GL=egl``) and runs in a child process (``python -m
adaptive_tracker.tools.render SCENE.json``), so a missing or broken GL stack never takes
the demo down. It needs Debian's ``libegl1`` (the EGL loader; ``apt-get install libegl1``,
as root); without it this prints that, instead of a traceback, and exits with code 3. A
video would need an encoder the project does not pin (ffmpeg), so ``.mp4`` is refused
with that reason.
"""

import ctypes.util
import json
import os
from pathlib import Path
import subprocess
import sys
from typing import Optional, Sequence

EGL_PACKAGE = 'libegl1'
NO_EGL = 3      # exit code: no EGL


def egl_missing() -> Optional[str]:
    """Return why headless rendering cannot work here (no EGL loader), or None."""
    if ctypes.util.find_library('EGL') is None:
        return (f'render: headless rendering needs EGL, which is not installed; on Debian: '
                f'apt-get install {EGL_PACKAGE} (as root)')
    return None


def write_scene(file: Path, xml: str, stamps: Sequence[float], qs: Sequence[Sequence[float]],
                path_points: Sequence[Sequence[float]], tips: Sequence[Sequence[float]],
                out: Path, frames: int = 6, title: str = '') -> Path:
    """Write what the renderer needs (model, joint samples, path, trace) as JSON."""
    file.write_text(json.dumps(dict(xml=xml, t=list(stamps), q=[list(q) for q in qs],
                                    path=[list(p) for p in path_points],
                                    tips=[list(p) for p in tips], out=str(out),
                                    frames=frames, title=title)))
    return file


def render_in_child(scene_file: Path, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    """Run this module on ``scene_file`` in a child process with ``MUJOCO_GL=egl``."""
    env = dict(os.environ, MUJOCO_GL='egl', PYOPENGL_PLATFORM='egl')
    return subprocess.run([sys.executable, '-m', 'adaptive_tracker.tools.render',
                           str(scene_file)], env=env, capture_output=True, text=True,
                          timeout=timeout_s)


def _xyz(p):
    return [*p, 0.0][:3] if len(p) < 3 else list(p[:3])


def render_strip(scene: dict) -> Path:
    """Render the scene's frames (MUJOCO_GL must already be egl) and save the PNG strip."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    import mujoco
    import numpy as np

    xml = scene['xml'].replace('<worldbody>', '<worldbody>\n    <light pos="0 0 3" '
                               'dir="0 0 -1" directional="true"/>', 1)
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    path = [_xyz(p) for p in scene['path']]
    tips = [_xyz(p) for p in scene['tips']]
    planar = all(abs(p[2]) < 1e-12 for p in path)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = np.mean(np.array(path), axis=0)
    cam.distance = 1.6
    cam.elevation, cam.azimuth = (-90.0, 90.0) if planar else (-25.0, 135.0)
    n = len(scene['q'])
    picks = [round(i * (n - 1) / max(scene['frames'] - 1, 1)) for i in range(scene['frames'])]
    images = []
    with mujoco.Renderer(model, 360, 360) as renderer:
        for k in picks:
            data.qpos[:] = scene['q'][k]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam)
            sc = renderer.scene
            # the trace a little larger than the path's dots: where it covers them, tracked
            for pts, rgba, size in ((path[::4], (0.9, 0.1, 0.1, 1.0), 0.003),
                                    (tips[:k + 1][::4], (0.1, 0.4, 1.0, 1.0), 0.005)):
                for p in pts:
                    if sc.ngeom >= sc.maxgeom:
                        break
                    mujoco.mjv_initGeom(sc.geoms[sc.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                        np.array([size, 0.0, 0.0]), np.array(p),
                                        np.eye(3).ravel(), np.array(rgba, dtype=np.float32))
                    sc.ngeom += 1
            images.append(renderer.render().copy())
    fig, axes = plt.subplots(1, len(images), figsize=(2.6 * len(images), 3.0))
    for ax, img, k in zip(np.atleast_1d(axes), images, picks):
        ax.imshow(img)
        ax.set_axis_off()
        ax.set_title(f't = {scene["t"][k]:.2f} s', fontsize=9)
    if scene.get('title'):
        fig.suptitle(scene['title'], fontsize=10)
    fig.tight_layout()
    out = Path(scene['out'])
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def main(argv=None) -> int:
    """Child process: render the scene file given as the one argument."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print('usage: python -m adaptive_tracker.tools.render SCENE.json', file=sys.stderr)
        return 2
    why = egl_missing()
    if why:
        print(why, file=sys.stderr)
        return NO_EGL
    os.environ.setdefault('MUJOCO_GL', 'egl')
    scene = json.loads(Path(argv[0]).read_text())
    out = render_strip(scene)
    print(f'render: wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
