"""The bytes simloc writes are a function of the pixels and the settings only (issue 22 §1):
whatever process, allocator state, thread, worker count or shard wrote them.

The PNG writer (simloc.format.png: libdeflate level 1; ISA-L before it, which once gave two
streams for one image: tests/data/png-two-streams) is the part whose output could depend on hidden
state: its buffers come from malloc, the library picks SSE/AVX2/AVX-512 code at run time, and it
may run with the GIL released. So
the same images are encoded in several processes, each under another allocator setting
(malloc filling new blocks with garbage and taking every block from the heap, CPython's debug
allocator with its other alignment and fill, several threads at once), in shuffled orders and
with the heap churned between encodes, and every hash must agree with the others and with the
files a render worker wrote. The slow tests repeat whole renders in every process layout and,
where qemu-user is installed, encode under emulated CPUs without AVX-512 and without AVX.
"""

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from simloc.format import png
from tests.conftest import ROOT, TUM_FRAMES, run_cli
from tests.simloc.test_png_two_streams import recorded_pixels
from tests.simloc.test_render_cli import byte_differences, file_bytes

WORKER = [sys.executable, "-m", "tests.simloc.encode_worker"]
# (allocator settings, threads): each line one process
SETTINGS = [
    ({}, 1),
    ({"MALLOC_PERTURB_": "165", "MALLOC_MMAP_THRESHOLD_": "33554432"}, 1),  # garbage-filled heap blocks
    ({"PYTHONMALLOC": "debug"}, 2),  # CPython's debug allocator: 0xCD fill, other alignment
    ({"MALLOC_PERTURB_": "90", "MALLOC_ARENA_MAX": "1"}, 4),  # four threads encoding at once
]


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _images(small_dataset: Path) -> tuple[dict, dict]:
    """Images to encode, and the hash each must give: for rendered frames, that of the file the
    render worker wrote; for the others, that of an encode in this process."""
    images, expected = {}, {}
    for path in sorted((small_dataset / "seq-01").glob("frame-00000[0-7].*.png")):
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        images[path.name] = img[..., ::-1] if img.ndim == 3 else img  # OpenCV hands colour back as BGR
        expected[path.name] = _sha(path.read_bytes())
    rng = np.random.default_rng(5)
    images["tum colour 640x480"] = cv2.imread(str(TUM_FRAMES / "TUM_color.png"), cv2.IMREAD_COLOR)[..., ::-1]
    images["tum depth 640x480"] = cv2.imread(str(TUM_FRAMES / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    images["noise 640x480"] = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)  # output larger than input
    flat = np.full((480, 640), 2000, np.uint16)
    flat[100:300, 200:500] = 65535
    images["flat depth with a hole"] = flat
    images["ISA-L's two-stream depth"] = recorded_pixels()
    for name in images:
        expected.setdefault(name, _sha(png.encode(np.ascontiguousarray(images[name]))))
    return {k: np.ascontiguousarray(v) for k, v in images.items()}, expected


def _encode_elsewhere(npz: Path, settings, repeats: int, prefix=()) -> list[dict]:
    procs = []
    for seed, (env, threads) in enumerate(settings):
        e = {**os.environ, **env}
        procs.append(subprocess.Popen([*prefix, *WORKER, str(npz), str(seed), str(threads), str(repeats)], cwd=ROOT,
                                      env=e, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    results = []
    for p, setting in zip(procs, settings):
        out, err = p.communicate(timeout=900)
        assert p.returncode == 0, f"{setting}: {err}"
        results.append((setting, json.loads(out)))
    return results


def _check(results, expected, repeats):
    bad = []
    for setting, hashes in results:
        for name, hs in hashes.items():
            assert len(hs) == repeats
            bad += [f"{name} under {setting}: encode {k} differs" for k, h in enumerate(hs) if h != expected[name]]
    assert not bad, "\n".join(bad)


def test_png_bytes_depend_only_on_the_pixels(small_dataset, tmp_path):
    images, expected = _images(small_dataset)
    assert sum(n.endswith(".color.png") for n in images) == 8 and len(images) == 4 * 8 + 5
    np.savez(tmp_path / "images.npz", **images)
    repeats = 3
    _check(_encode_elsewhere(tmp_path / "images.npz", SETTINGS, repeats), expected, repeats)


@pytest.mark.slow
def test_png_bytes_depend_only_on_the_pixels_over_thousands_of_encodes(small_dataset, tmp_path):
    """The same check at 100 encodes of every image in each of the four processes (14 800 encodes):
    ISA-L's two streams came about once in a few thousand frames, so a rare case has room to show."""
    images, expected = _images(small_dataset)
    np.savez(tmp_path / "images.npz", **images)
    repeats = 100
    _check(_encode_elsewhere(tmp_path / "images.npz", SETTINGS, repeats), expected, repeats)


def test_a_planted_dependence_on_hidden_state_is_caught(small_dataset, tmp_path):
    """The same check fails for an encoder whose bytes depend on something besides the pixels
    (here a deflate level drawn at random per encode), so its agreement above is not vacuous."""
    images, expected = _images(small_dataset)
    np.savez(tmp_path / "images.npz", **{k: v for k, v in images.items() if k.endswith(".color.png")})
    results = _encode_elsewhere(tmp_path / "images.npz", [({"ENCODE_WORKER_PLANT": "1"}, 1)], 4)
    with pytest.raises(AssertionError, match="differs"):
        _check(results, expected, 4)


@pytest.mark.slow
def test_png_bytes_are_the_same_on_other_cpus(small_dataset, tmp_path):
    """libdeflate (as ISA-L did) picks its code by the CPU (SSE4.2, AVX, AVX2, AVX-512): the same bytes from each.
    Needs qemu-user (`qemu-x86_64`, Debian's qemu-user) to run the worker on emulated CPUs."""
    qemu = shutil.which("qemu-x86_64")
    if qemu is None:
        pytest.skip("qemu-x86_64 not installed (apt-get install qemu-user)")
    images, expected = _images(small_dataset)
    np.savez(tmp_path / "images.npz", **images)
    for cpu in ("Nehalem", "SandyBridge", "Haswell-v4"):  # SSE4.2; AVX; AVX2 (no AVX-512)
        _check(_encode_elsewhere(tmp_path / "images.npz", [({}, 1)], 1, prefix=(qemu, "-cpu", cpu)), expected, 1)


RENDER = ["--scene", "room", "--frames", 24, "--sequences", 3, "--test-sequences", 1, "--width", 96, "--height", 72,
          "--sensor", "kinect_v1", "--no-progress"]


@pytest.mark.slow
def test_renders_give_the_same_files_in_every_process_layout_again_and_again(tmp_path):
    """Whole renders, repeated: one worker in the command's process, two spawned workers, and two
    shards writing one folder at once; every file's hash must match the first render's."""
    reference = None
    for round_ in range(4):
        d = tmp_path / f"r{round_}"
        run_cli("render", *RENDER, "--out", d / "one", "--workers", 1)
        run_cli("render", *RENDER, "--out", d / "two", "--workers", 2)
        shards = [subprocess.Popen([sys.executable, "-m", "simloc", "render", *map(str, RENDER), "--out",
                                    str(d / "shards"), "--workers", "1", "--shard", f"{i}/2"], cwd=ROOT,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for i in (1, 2)]
        for p in shards:
            assert p.wait(timeout=600) == 0, p.stderr.read()
        for layout in ("one", "two", "shards"):
            got = {k: _sha(v) for k, v in file_bytes(d / layout).items()}
            reference = reference or got
            diff = sorted(k for k in reference if got.get(k) != reference[k])
            assert not diff and got.keys() == reference.keys(), \
                f"round {round_}, {layout}: {byte_differences(d / layout, tmp_path / 'r0' / 'one')[:5]}"
        if round_:
            shutil.rmtree(d)  # round 0 stays: the reference a failure is diagnosed against
