"""Shared fixtures.

torch is imported before anything imports OpenGL: in one process, Mesa's llvmpipe must come
after triton's LLVM (the two LLVMs crashed when OpenGL came first). Tests that render in-process rely on this order.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

# Idle OpenMP threads sleep instead of spinning: on a loaded 2-core machine spinning made
# torch 5-6x slower (fusionloc sets the same when it is imported before torch).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# Under pytest-xdist (`make test`) the worker processes share the cores: each gets its share of
# OpenMP threads (torch, Open3D, and the commands the tests start inherit it) instead of all of them.
_XDIST_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT") or 1)
if _XDIST_WORKERS > 1:
    os.environ.setdefault("OMP_NUM_THREADS", str(max(1, (os.cpu_count() or 1) // _XDIST_WORKERS)))

import torch  # noqa: E402, F401  (import order matters, see above; pytest imports no OpenGL)

ROOT = Path(__file__).resolve().parents[1]
# Committed test data (tests/data/*/README.md names each file's origin and licence).
DATA = ROOT / "tests" / "data"
TUM_FRAMES = DATA / "tum-kinect-v1"  # one TUM RGB-D Kinect v1 frame, CC BY 4.0
# Real frames whose licences keep them out of the repository (NYU Depth v2, vReLoc, BundleFusion)
# are opt-in: SIMLOC_REALDATA=DIR, a folder laid out as described in its SOURCES.md
# (tum-kinect-v1/, nyu-kinect-v1/, vreloc-realsense/, bundlefusion-structure/).
REALDATA = Path(os.environ["SIMLOC_REALDATA"]) if os.environ.get("SIMLOC_REALDATA") else None


def realdata(folder: str = "") -> Path:
    """`SIMLOC_REALDATA/folder`; skips the calling test when SIMLOC_REALDATA is not set, fails it
    when the variable is set but the folder is missing (the user asked for these tests)."""
    if REALDATA is None:
        pytest.skip("real-data test, opt-in: set SIMLOC_REALDATA=DIR (a folder with tum-kinect-v1/, "
                    "nyu-kinect-v1/, vreloc-realsense/, bundlefusion-structure/)")
    path = REALDATA / folder
    if not path.exists():
        pytest.fail(f"SIMLOC_REALDATA={REALDATA} has no {folder or 'folder'}")
    return path


# ---- files with the quirks of real datasets, generated (their licences keep the real ones out)

def write_nyu_raw_pgm(path: Path, raw) -> Path:
    """An NYU Depth v2 raw depth frame: a P5 PGM whose header says maxval 65535 but whose samples
    are little-endian uint16 disparities (2047 = invalid; metres = 351.3 / (1092.5 - raw))."""
    import numpy as np

    raw = np.asarray(raw, dtype="<u2")
    h, w = raw.shape
    Path(path).write_bytes(f"P5 {w} {h} 65535\n".encode() + raw.tobytes())
    return Path(path)


def _rigid(rng, angle=0.6, extent=1.0):
    import numpy as np
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * angle).as_matrix()
    T[:3, 3] = rng.uniform(-extent, extent, 3)
    return T


def _rgbd(rng, h=480, w=640, depth_mm=(500, 4000), invalid=0.05):
    """A colour image and a millimetre depth map (0 = invalid on an `invalid` share, never 65535)."""
    import numpy as np

    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    ramp = np.linspace(depth_mm[0], depth_mm[1], w)[None, :] + np.zeros((h, 1))
    depth = (ramp + rng.normal(0, 5, (h, w))).astype(np.uint16)
    depth[rng.random((h, w)) < invalid] = 0
    return color, depth


def write_vreloc_like_frame(folder: Path, seed: int = 0):
    """One frame as vReLoc (RealSense D435) writes it in 7-Scenes naming: PNG colour, millimetre
    depth with 0 = invalid and no 65535, and a comma-separated pose.txt (LF, 16-17 significant
    digits, last row `0,0,0,1`). Returns the 4x4 pose written."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    color, depth = _rgbd(rng)
    cv2.imwrite(str(folder / "frame-000000.color.png"), color)
    cv2.imwrite(str(folder / "frame-000000.depth.png"), depth)
    T = _rigid(rng)
    rows = [",".join(repr(float(v)) for v in T[r]) for r in range(3)] + ["0,0,0,1"]
    (folder / "frame-000000.pose.txt").write_bytes(("\n".join(rows) + "\n").encode())
    return T


def write_bundlefusion_like_frames(folder: Path, seed: int = 0):
    """Two frames as BundleFusion (Structure Sensor) writes them: JPEG colour, millimetre depth
    with 0 = invalid, pose.txt space-separated with CRLF and no final newline, 6 significant
    digits with 3-digit exponents (`-6.79164e-006`), frame 0 the identity written as integers.
    Returns the (2, 4, 4) poses as written (rounded)."""
    import cv2
    import numpy as np

    rng = np.random.default_rng(seed)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    T1 = _rigid(rng, angle=0.002, extent=0.00001)  # a small first motion: tiny values, e-006
    poses = []
    for i, T in enumerate((np.eye(4), T1)):
        color, depth = _rgbd(rng, depth_mm=(500, 3200))
        cv2.imwrite(str(folder / f"frame-{i:06d}.color.jpg"), color)
        cv2.imwrite(str(folder / f"frame-{i:06d}.depth.png"), depth)
        if i == 0:
            cells = [[f"{int(v)}" for v in row] for row in T]
        else:
            cells = [[re.sub(r"e([+-])(\d\d)$", r"e\g<1>0\2", f"{v:g}") for v in row] for row in T]
        text = "\r\n".join(" ".join(row) for row in cells)
        (folder / f"frame-{i:06d}.pose.txt").write_bytes(text.encode())
        poses.append(np.array([[float(c) for c in row] for row in cells]))
    return np.stack(poses)


def run_cli(*args, check=True, timeout=600, env=None):
    """Run `python -m simloc ARGS` in a fresh process; returns CompletedProcess."""
    e = dict(os.environ)
    e.update(env or {})
    p = subprocess.run([sys.executable, "-m", "simloc", *map(str, args)], capture_output=True, text=True,
                       timeout=timeout, env=e, cwd=ROOT)
    if check and p.returncode != 0:
        raise AssertionError(f"simloc {' '.join(map(str, args))} failed ({p.returncode}):\n{p.stderr}")
    return p


def run_main(*args, check=True, env=None):
    """`simloc ARGS` through the CLI's own `main` in this process, for commands a test needs only
    the result of: a refusal, a print, the render that makes its data (a fresh interpreter costs
    about 1.5 s of imports each). Returns a CompletedProcess with its exit status and what it
    printed; argparse's usage errors exit 2 as they would from the console. The environment is
    restored afterwards (OpenMP settings and the like), except the OpenGL platform once OpenGL is
    imported: that choice is made once per process, and simloc checks that the variable still
    names it."""
    import contextlib
    import io

    from simloc.commands.cli import main

    argv = [str(a) for a in args]
    saved = dict(os.environ)
    os.environ.update(env or {})
    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(argv)
            except SystemExit as e:  # argparse: --help, usage errors
                code = 0 if e.code is None else e.code if isinstance(e.code, int) else 2
    finally:
        platform = os.environ.get("PYOPENGL_PLATFORM")
        os.environ.clear()
        os.environ.update(saved)
        if "OpenGL" in sys.modules and platform is not None:
            os.environ["PYOPENGL_PLATFORM"] = platform
    if check and code != 0:
        raise AssertionError(f"simloc {' '.join(argv)} failed ({code}):\n{err.getvalue()}")
    return subprocess.CompletedProcess(["simloc", *argv], code, out.getvalue(), err.getvalue())


@pytest.fixture(scope="session")
def room_built():
    from simloc.scene.build import build_scene
    from simloc.scene.library import resolve_scene

    return build_scene(resolve_scene("room"))


def shared_folder(tmp_path_factory, name: str, make) -> Path:
    """A folder made once per test run by `make(path)`, read-only for the tests that use it.

    In one process this is a session fixture's own temporary folder. Under pytest-xdist (`make
    test` runs the suite in parallel), every worker process would otherwise make its own copy: here
    the first worker to ask makes it in the run's shared temporary folder while the others wait on a
    file lock, and they all use that one."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        path = tmp_path_factory.mktemp(name) / name
        make(path)
        return path
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp().parent  # shared by the workers of this run
    path, done = root / name / name, root / name / ".done"
    with FileLock(str(root / f"{name}.lock")):
        if not done.is_file():
            if path.exists():
                shutil.rmtree(path)  # left half-made by a worker that failed
            make(path)
            done.touch()
    return path


# a small kinect_v1 render of room, for the byte-identity, resume and shard tests
SMALL = ["--scene", "room", "--frames", 60, "--sequences", 3, "--test-sequences", 1,
         "--width", 96, "--height", 72, "--no-progress"]


@pytest.fixture(scope="session")
def small_ref(tmp_path_factory):
    """SMALL rendered once with one worker: the reference the byte-identity tests compare with, and
    a finished render for the tests that resume or replace one (they work on a copy)."""
    return shared_folder(tmp_path_factory, "small-ref", lambda out: run_main("render", *SMALL, "--out", out,
                                                                            "--workers", 1))


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory):
    """A small rendered room dataset: 3 sequences x 40 frames at 160x120, ideal sensor."""
    return shared_folder(tmp_path_factory, "room", lambda out: run_main(
        "render", "--scene", "room", "--frames", 120, "--sequences", 3, "--test-sequences", 1, "--width", 160,
        "--height", 120, "--sensor", "ideal", "--out", out, "--workers", 1, "--no-progress"))
