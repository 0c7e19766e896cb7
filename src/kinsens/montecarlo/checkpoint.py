"""Checkpoints of the Monte-Carlo stage: a killed run resumes from its finished pose ranges.

A checkpoint folder holds one file per finished pose range of one Monte-Carlo
job (model x pose set). Every file carries the key of what determines its
numbers -- the canonical study text after overrides, the seed, the sample
sizes, the kinsens version and the job -- and is used only if the key matches.
Files name pose ranges, not chunk indices: per-pose results do not depend on
how poses are chunked, so a run resumed with another ``n_jobs`` or chunk size
reuses them and gives bit-identical results. Files are written atomically
(temporary name, then rename). The folder is removed when the report is
written.
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
from pathlib import Path

__all__ = ["Checkpoint", "plan_chunks", "study_key"]


def study_key(spec, config, version: str) -> str:
    """The hash of everything that determines the Monte-Carlo numbers of a study run."""
    settings = {k: getattr(config, k) for k in ("samples", "trajectories", "morris_levels", "bootstrap",
                                                  "conf_level", "second_order", "spec_mm", "spec_arcsec", "convergence")}
    blob = json.dumps({"study": spec.text, "seed": spec.seed, "settings": settings, "version": version},
                      sort_keys=True, default=repr)
    return hashlib.sha256(blob.encode()).hexdigest()


class Checkpoint:
    """Finished pose ranges on disk, under ``folder``, valid for ``key``."""

    def __init__(self, folder, key: str):
        self.folder = Path(folder)
        self.key = key
        self.reused = 0  # pose ranges taken from disk in this run
        self.total = 0  # pose ranges of this run

    def _path(self, job: str, start: int, stop: int) -> Path:
        return self.folder / f"{job}.{start}-{stop}.pkl"

    def load(self, job: str) -> dict:
        """``{(start, stop): part}`` of the finished ranges of ``job`` whose key matches."""
        out = {}
        if not self.folder.is_dir():
            return out
        for p in self.folder.glob(f"{job}.*-*.pkl"):
            try:
                with open(p, "rb") as fh:
                    data = pickle.load(fh)
            except Exception:  # a damaged file is recomputed, never trusted
                continue
            if isinstance(data, dict) and data.get("key") == self.key and data.get("job") == job:
                out[(int(data["start"]), int(data["stop"]))] = data["part"]
        return out

    def save(self, job: str, start: int, stop: int, part: dict) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        final = self._path(job, start, stop)
        tmp = final.with_name(f".{final.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as fh:
            pickle.dump({"key": self.key, "job": job, "start": start, "stop": stop, "part": part}, fh,
                        protocol=pickle.HIGHEST_PROTOCOL)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)

    def remove(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def plan_chunks(n: int, size: int, done: dict, n_chunks: int | None = None) -> list[tuple[slice, dict | None]]:
    """Cover poses ``0..n`` by the finished ranges in ``done`` and new chunks of at most ``size`` between them.

    With nothing done and ``n_chunks`` given, the poses are shared out in exactly ``n_chunks`` contiguous
    chunks whose sizes differ by at most one (each at most ``ceil(n / n_chunks)``), e.g. 105 poses in 28
    chunks of 3 or 4 where chunks of 4 would give 27: a count that is a multiple of the workers.
    """
    if not done and n_chunks:
        k = max(1, min(int(n_chunks), n))
        cuts = [n * i // k for i in range(k + 1)]
        return [(slice(a, b), None) for a, b in zip(cuts, cuts[1:])]
    starts = {a: (a, b) for a, b in done}
    plan, i = [], 0
    while i < n:
        if i in starts and starts[i][1] <= n:
            a, b = starts[i]
            plan.append((slice(a, b), done[(a, b)]))
            i = b
            continue
        nxt = min([a for a in starts if a > i] + [n])
        stop = min(i + size, nxt)
        plan.append((slice(i, stop), None))
        i = stop
    return plan
