"""The stages of a ``train.py`` run as the run executes them: its own log lines, and its memory.

A run logs the start and end of every stage (:mod:`kneefm.progress`), each line in Hydra's format
``[2026-01-02 10:11:12,345][kneefm.progress][INFO] - <message>``:

- ``<name>: started`` / ``<name>: started (<N> items)``;
- ``<name>: done in <duration>`` / ``<name>: failed after <duration>`` (:func:`kneefm.progress.stage`);
- ``<name>: done, <N> items in <duration> (<rate>)`` / ``<name>: stopped after <N> items in ...``
  (:func:`kneefm.progress.progress`).

:func:`parse_stages` pairs them into :class:`Stage` records (start and end from the time stamps,
the logged duration beside them; nested stages, such as the matching inside the mapping stage,
keep their parent's name); :func:`stage_key` names the kind of stage across runs (``shapes``,
``descriptors``, ``anchor geodesics``, ``pseudo-GT pairs``, ``training``, ``mapping``,
``matching``, ``SSM stage``, ...) so that runs of different sizes can be compared.
:func:`run_train` runs ``train.py`` as a subprocess, keeps its log, and samples the memory of its
process tree (the run and its workers: resident set, and proportional set where Linux gives it,
which counts pages shared between the workers once) so that every stage gets its peak.
Used by ``experiments/scale.py`` and ``experiments/benchmark.py --only run``.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Iterable, Sequence

ROOT = Path(__file__).resolve().parents[1]

LINE = re.compile(r"^\[(?P<time>\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]\[(?P<logger>[^\]]+)\]\[(?P<level>\w+)\] - "
                  r"(?P<msg>.*)$")
START = re.compile(r"^(?P<name>.+): started(?: \((?P<items>\d+) items\))?$")
END = re.compile(r"^(?P<name>.+): (?P<how>done in|failed after) (?P<duration>.+)$")
END_COUNTED = re.compile(r"^(?P<name>.+): (?P<how>done,|stopped after) (?P<items>\d+) items in (?P<duration>.+) "
                         r"\((?P<rate>[^()]*)\)$")
ENDINGS = {"done in": "done", "failed after": "failed", "done,": "done", "stopped after": "stopped"}
DURATION = re.compile(r"^(?:(?P<h>\d+) h )?(?:(?P<min>\d+) min)?\s*(?:(?P<s>[\d.]+) s)?$")

#: kinds of stage, first match wins: (pattern on the stage's name, key)
STAGE_KEYS: tuple[tuple[str, str], ...] = (
    (r"^phantom .*: subjects$", "phantom"),
    (r"^checking (label maps|meshes)$", "label-map checks"),
    (r"^shapes ", "shapes"),
    (r"^descriptors ", "descriptors"),
    (r"^anchor geodesics", "anchor geodesics"),
    (r"^ICP pseudo-ground-truth pairs$", "pseudo-GT pairs"),
    (r"^training .*: steps$", "training"),
    (r"^mapping \(", "mapping"),
    (r": template -> subjects$", "matching"),
    (r"^SSM stage", "SSM stage"),
)


def parse_duration(text: str) -> float:
    """Seconds of a :func:`kneefm.progress.duration` string: ``0.42 s``, ``12.3 s``, ``4 min 05 s``,
    ``1 h 02 min``."""
    m = DURATION.match(text.strip())
    if not m or not any(m.groupdict().values()):
        raise ValueError(f"not a duration: {text!r}")
    return 3600.0 * int(m["h"] or 0) + 60.0 * int(m["min"] or 0) + float(m["s"] or 0.0)


def stage_key(name: str) -> str:
    """The kind of a stage (:data:`STAGE_KEYS`), or its name when it is none of them."""
    return next((key for pattern, key in STAGE_KEYS if re.search(pattern, name)), name)


@dataclass
class Stage:
    """One stage of a run: ``start`` / ``end`` in seconds since the epoch (from the log's time
    stamps, ms resolution), ``seconds`` as the run logged it, ``items`` for counted stages,
    ``status`` done | failed | stopped | open (no end line), ``parent`` the stage it ran in."""

    name: str
    start: float
    end: float | None = None
    seconds: float | None = None
    items: int | None = None
    status: str = "open"
    parent: str | None = None
    peak_rss_mb: float | None = None
    peak_pss_mb: float | None = None

    @property
    def key(self) -> str:
        return stage_key(self.name)

    @property
    def wall_s(self) -> float | None:
        """End minus start from the time stamps (``seconds`` is the logged, rounded duration)."""
        return None if self.end is None else self.end - self.start

    def as_dict(self) -> dict:
        return {**asdict(self), "key": self.key, "wall_s": self.wall_s}


def _stamp(text: str) -> float:
    return datetime.strptime(text, "%Y-%m-%d %H:%M:%S,%f").timestamp()   # local time, like time.time()


def parse_stages(lines: Iterable[str]) -> list[Stage]:
    """The stages of a run's log lines (module docstring), in the order they started."""
    stages: list[Stage] = []
    open_: list[Stage] = []
    for line in lines:
        m = LINE.match(line.rstrip("\n"))
        if not m or m["logger"] != "kneefm.progress":
            continue
        at, msg = _stamp(m["time"]), m["msg"]
        if (s := START.match(msg)) is not None:
            stage = Stage(s["name"], at, items=int(s["items"]) if s["items"] else None,
                          parent=open_[-1].name if open_ else None)
            stages.append(stage)
            open_.append(stage)
            continue
        e = END_COUNTED.match(msg) or END.match(msg)
        if e is None:
            continue
        match = next((st for st in reversed(open_) if st.name == e["name"]), None)
        if match is None:
            continue
        open_.remove(match)
        match.end, match.seconds = at, parse_duration(e["duration"])
        match.status = ENDINGS[e["how"]]
        if "items" in e.groupdict() and e["items"] is not None:
            match.items = int(e["items"])
    return stages


# ---------------------------------------------------------------------------------------- memory
@dataclass
class MemorySampler:
    """Samples the memory of a process and its children every ``every_s`` seconds in a thread:
    ``samples`` of (time, RSS sum MB, PSS sum MB or None). RSS counts pages shared between the
    workers once per process (an upper bound); PSS splits them (Linux; ``None`` elsewhere)."""

    pid: int
    every_s: float = 0.5
    samples: list[tuple[float, float, float | None]] = field(default_factory=list)

    def __post_init__(self):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="memory sampler", daemon=True)

    def __enter__(self) -> "MemorySampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    def sample(self) -> tuple[float, float, float | None] | None:
        import psutil

        try:
            root = psutil.Process(self.pid)
            procs = [root, *root.children(recursive=True)]
        except psutil.Error:
            return None
        rss = pss = 0.0
        have_pss = True
        for p in procs:
            try:
                if have_pss:
                    info = p.memory_full_info()
                    rss += info.rss
                    pss_value = getattr(info, "pss", None)
                    if pss_value is None:
                        have_pss = False
                    else:
                        pss += pss_value
                else:
                    rss += p.memory_info().rss
            except (psutil.AccessDenied, psutil.ZombieProcess):
                have_pss = False
            except psutil.Error:                     # the process ended between listing and reading
                continue
        return time.time(), rss / 2 ** 20, (pss / 2 ** 20 if have_pss else None)

    def _run(self) -> None:
        while True:
            got = self.sample()
            if got is not None:
                self.samples.append(got)
            if self._stop.wait(self.every_s):
                return

    @property
    def peak_rss_mb(self) -> float:
        return max((s[1] for s in self.samples), default=float("nan"))

    @property
    def peak_pss_mb(self) -> float | None:
        values = [s[2] for s in self.samples if s[2] is not None]
        return max(values) if values else None

    def peaks_between(self, start: float, end: float) -> tuple[float | None, float | None]:
        """Peak RSS and PSS (MB) of the samples taken in ``[start, end]``; a stage shorter than the
        sampling interval gets the larger of the two samples that bracket it (``None`` outside the
        sampled time)."""
        inside = [s for s in self.samples if start <= s[0] <= end]
        if not inside:
            before = [s for s in self.samples if s[0] < start][-1:]
            after = [s for s in self.samples if s[0] > end][:1]
            inside = before + after if before and after else []     # outside the sampled time: unknown
        if not inside:
            return None, None
        pss = [s[2] for s in inside if s[2] is not None]
        return max(s[1] for s in inside), (max(pss) if pss else None)


# ---------------------------------------------------------------------------------------- runs
@dataclass
class RunRecord:
    """One ``train.py`` run: its command, exit code, wall time, memory peaks, stages and log file."""

    command: list[str]
    returncode: int
    wall_s: float
    peak_rss_mb: float
    peak_pss_mb: float | None
    stages: list[Stage]
    log_path: str

    def top_level(self) -> list[Stage]:
        """The stages that ran inside no other stage (their durations add up)."""
        return [s for s in self.stages if s.parent is None]

    def as_dict(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != "stages"}
        return {**d, "stages": [s.as_dict() for s in self.stages]}


def run_train(overrides: Sequence[str], log_path: str | Path, *, env: dict | None = None, sample_s: float = 0.5,
              timeout_s: float | None = None, python: str = sys.executable) -> RunRecord:
    """``python train.py <overrides>`` in the repository root, its output (stdout and stderr) in
    ``log_path``, the memory of its process tree sampled every ``sample_s`` seconds; returns its
    stages with the peak memory during each. ``env`` is added to this environment (``CI=1`` is
    set, so that counted stages log lines instead of drawing bars)."""
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    command = [python, "train.py", *overrides]
    full_env = {**os.environ, "CI": "1", **(env or {})}
    start = time.time()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(command, cwd=ROOT, env=full_env, stdout=log, stderr=subprocess.STDOUT, text=True)
        with MemorySampler(proc.pid, sample_s) as memory:
            try:
                returncode = proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                proc.kill()
                returncode = proc.wait()
    wall = time.time() - start
    text = log_path.read_text(errors="replace")
    stages = parse_stages(text.splitlines())
    for s in stages:
        s.peak_rss_mb, s.peak_pss_mb = memory.peaks_between(s.start, s.end if s.end is not None else time.time())
    return RunRecord(command=command, returncode=returncode, wall_s=wall, peak_rss_mb=memory.peak_rss_mb,
                     peak_pss_mb=memory.peak_pss_mb, stages=stages, log_path=str(log_path))


def newest_run_dir(log_dir: str | Path, task: str) -> Path | None:
    """The newest run directory of ``task`` (``<method>_<structure>``) under a ``paths.log_dir``."""
    runs = sorted((Path(log_dir) / "runs" / task).glob("*"))
    return runs[-1] if runs else None
