"""Encode images with simloc's PNG writer in a process of its own and print each one's SHA-256.

`python -m tests.simloc.encode_worker IMAGES.npz SEED THREADS REPEATS` encodes every image of the
.npz REPEATS times, in an order shuffled by SEED, from THREADS threads at once, with the heap
churned between encodes (random-sized blocks of random bytes allocated and freed), and prints a
JSON object {name: [sha256 of each encode]}. tests/simloc/test_reproducible_bytes.py runs it
under different allocators and allocator settings and compares the hashes. ENCODE_WORKER_PLANT=1
plants a bug for that test to catch: each encode draws its deflate level at random (1 or 2).
"""

import hashlib
import json
import os
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from simloc.format import png


def main(path: str, seed: int, threads: int, repeats: int) -> None:
    images = dict(np.load(path))
    rng = np.random.default_rng(seed)
    jobs = [name for name in images for _ in range(repeats)]
    rng.shuffle(jobs)
    junk = []

    plant = os.environ.get("ENCODE_WORKER_PLANT") == "1"

    def encode(name: str) -> tuple[str, str]:
        if plant:
            png.DEFLATE_LEVEL = int(rng.integers(1, 3))
        return name, hashlib.sha256(png.encode(images[name])).hexdigest()

    hashes: dict[str, list[str]] = {name: [] for name in images}
    with ThreadPoolExecutor(threads) as pool:
        for k in range(0, len(jobs), threads):
            # leave freed blocks of random bytes where the encoder's buffers may land next
            junk.append(rng.integers(0, 256, int(rng.integers(1 << 10, 1 << 21)), dtype=np.uint8).tobytes())
            if len(junk) > 4:
                junk.pop(int(rng.integers(0, len(junk))))
            for name, h in pool.map(encode, jobs[k:k + threads]):
                hashes[name].append(h)
    json.dump(hashes, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]))
