"""Generation time of ``toothseg.synth.make_arch`` at 5k-500k faces (both jaws, scan and cast).

Run: ``.venv/bin/python benchmarks/bench_synth.py`` (prints one line per case; best of 3).
"""

from __future__ import annotations

import time

from toothseg.synth import make_arch


def main() -> None:
    for jaw in ("upper", "lower"):
        for n in (5000, 50000, 250000, 500000):
            for base in (False, True):
                best, faces = float("inf"), 0
                for _ in range(3):
                    t = time.perf_counter()
                    a = make_arch(jaw, n_faces=n, seed=0, base=base)
                    best = min(best, time.perf_counter() - t)
                    faces = a.mesh.n_faces
                print(f"{jaw:5s} target {n:6d} {'cast' if base else 'scan'}: {faces:6d} faces "
                      f"({100 * (faces - n) / n:+.1f} %), {best:.2f} s")


if __name__ == "__main__":
    main()
