"""A labelling run: manifest frames -> depth -> labels + quadtrees -> HDF5 shards and index.

Shard group g holds manifest frames [g*K, (g+1)*K) in manifest order and is written as
`shard-{g:05d}.h5`, so names and contents do not depend on --workers or --num-shards.  With
--num-shards M --shard-index i this process takes the groups with g % M == i and writes
`index-{i}-of-{M}.json`; `merge_index` (`qseg-pipeline index DIR`) joins the parts into
`index.json`, which a single-process run (M = 1) writes itself, last.

Resume: a complete shard whose config and manifest hashes match, and whose bytes match the sha256
an index of this run lists for it (or, listed by none, that reads back intact), is kept; any other
file of a group is redone; so is a group whose frames' input files changed since its shard was
written (`pipeline.labelling.fingerprints`), and with --retry-failed one holding frames that failed
(`pipeline.labelling.retry`, which also says which came back).  Frames that fail
go to the shard's `failures` attribute and `failures.csv`.

Faults: one run per --out at a time, or the shares of one split run (`run_lock`); a dead worker, a full disk or Ctrl-C stop the run
with one message and leave only complete shards (`pipeline.labelling.pool`, `pipeline.base.run_interrupt`); a run in
which no frame could be labelled leaves only failures.csv (`pipeline.labelling.output`).
"""

from __future__ import annotations

import collections
import csv
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

from tqdm import tqdm

from labels.config import LabelConfig
from pipeline import __version__
from pipeline.depth.scores import DepthScorer, labels_gates, summarize_scores
from labels.errors import FrameError
from pipeline.base.io_utils import atomic_path, config_hash
from pipeline.labelling.output import (
    LabellingError, check_writable, missing_dirs, part_index_name, prepare_output, remove_if_empty, user_path,
    verified_kept, write_cause,
)
from pipeline.labelling.fingerprints import FingerprintInputs, GroupInputs, frames_hash
from pipeline.labelling.pool import WorkerLost, outcomes
from pipeline.labelling.retry import earlier_failures, retry_notes
from pipeline.labelling.work import LOW_CONFIDENCE, STEPS, FrameOutcome, FrameWork, target_size
from pipeline.base.run_interrupt import interrupt_guard
from pipeline.base.run_lock import RunLocked, hold_share_locks
from pipeline.shards.parts import idle_tasks_note, missing_parts, missing_text
from pipeline.shards.store import (
    IMAGE_GZIP_LEVEL, INDEX_NAME, SCHEMA_VERSION, ShardError, ShardWriter, check_image_gzip, index_entry,
    read_index, shard_name, shard_status, write_index,
)

__all__ = ["LabellingError", "LabelRunConfig", "RunSummary", "run_labelling", "merge_index", "part_index_name",
           "check_writable", "DEFAULT_MIN_CONFIDENCE", "KITTI_MIN_CONFIDENCE", "summarize_confidence"]
# LabellingError, part_index_name, check_writable: from pipeline.labelling.output

# The threshold `make labels` passes (MIN_CONFIDENCE) for real KITTI roots: on 6 synthetic scenes and
# 48 degraded copies (every backend's depth, the shipped checkpoint), the geometric mean of the lowest
# untouched frame's confidence and the highest of a copy over 40 % D1-all (benchmarks/bench_confidence.py
# --synthetic ... --fit), chosen without the real GT frames; checked on them and their degraded copies
# after.  `make labels` passes it for every stereo backend, 0 for DEPTH=gt (SGBM, without network terms,
# ranked real frames poorly when it was set and got 0; with its fill_consistency term it meets the target
# only just, and its threshold check holds at 0.59, so it filters too; tests/test_make_labels.py).  The
# command's own default keeps every frame: a barely trained network or tiny synthetic scenes score below it.
KITTI_MIN_CONFIDENCE = 0.59
DEFAULT_MIN_CONFIDENCE = 0.0


# Bounds of the run's size-like fields: a shard's quadtree nodes are held in memory until it is
# written, and each worker is a process holding the backend.
MAX_FRAMES_PER_SHARD = 65536
MAX_WORKERS = 256
MAX_NUM_SHARDS = 1 << 20


@dataclass(frozen=True)
class LabelRunConfig:
    """How the run is organised (none of it changes the labels): K frames per shard, processes,
    this machine's share (shard_index of num_shards), depth stored, the image's gzip level (None:
    stored without deflate, the fast default; 1..9 smaller files, ~35 ms per real frame more),
    overwrite, progress bar, and whether the depth backend runs in the main process while workers
    read and label (automatic for a CUDA backend, which forked workers cannot use); and the depth
    scoring (pipeline.depth.scores): the first `score_per_shard` frames with GT of each shard are
    scored (0: none), with SGBM beside a backend that is not SGBM when `score_sgbm`.  A sample,
    because scoring is not free: KITTI-style hole filling plus one SGBM pass cost about half a
    second per 1242x375 frame on one core.  Unlike the rest, `min_confidence` changes which frames
    are labelled (frames whose depth confidence is below it are left out and listed as failures),
    so it is part of the run's config (section `filter`)."""

    frames_per_shard: int = field(default=256, metadata={"help": "Frames per shard file (K)."})
    workers: int = field(default=1, metadata={"help": "Parallel worker processes."})
    num_shards: int = field(default=1, metadata={"help": "Split the run over this many machines."})
    shard_index: int = field(default=0, metadata={"help": "This machine's share, 0..num-shards-1."})
    store_depth: bool = field(default=False, metadata={"help": "Also store depth (float16 m) per frame."})
    image_gzip: int | None = field(default=IMAGE_GZIP_LEVEL, metadata={
        "help": "Deflate /image at this gzip level 1..9 (smaller files, ~35 ms more per real frame) "
                "[default: stored without deflate]."})
    overwrite: bool = field(default=False, metadata={"help": "Replace output written with a different config."})
    retry_failed: bool = field(default=False, metadata={
        "help": "Relabel the shards holding frames that failed in an earlier run into --out (not those left "
                "out for a low confidence), and say which came back."})
    progress: bool = True
    depth_in_main: bool = False  # also chosen automatically for a CUDA backend
    score_per_shard: int = field(default=8, metadata={
        "help": "Score the depth on the first N frames with GT of each shard (0: none)."})
    score_sgbm: bool = field(default=True, metadata={
        "help": "SGBM scored beside the backend on frames with GT (the depth gate's reference)."})
    min_confidence: float = field(default=DEFAULT_MIN_CONFIDENCE, metadata={
        "help": "Leave out (list in failures.csv) the frames whose depth confidence without GT is below "
                "this (0..1; 0: keep all; see stereonet.confidence)."})

    def __post_init__(self) -> None:
        if not (isinstance(self.min_confidence, (int, float)) and 0 <= self.min_confidence <= 1):
            raise LabellingError(f"min_confidence must be a number in [0, 1], got {self.min_confidence!r}")
        if self.score_per_shard < 0:
            raise LabellingError(f"score_per_shard must be >= 0, got {self.score_per_shard}")
        if self.frames_per_shard < 1 or self.workers < 1:
            raise LabellingError(f"frames_per_shard and workers must be >= 1, got "
                                 f"{self.frames_per_shard}, {self.workers}")
        for name, top in (("frames_per_shard", MAX_FRAMES_PER_SHARD), ("workers", MAX_WORKERS),
                          ("num_shards", MAX_NUM_SHARDS), ("score_per_shard", MAX_FRAMES_PER_SHARD)):
            if getattr(self, name) > top:
                raise LabellingError(f"{name} must be at most {top}, got {getattr(self, name)}")
        if self.num_shards < 1 or not 0 <= self.shard_index < self.num_shards:
            raise LabellingError(f"need 0 <= shard_index < num_shards, got {self.shard_index} of {self.num_shards}")
        try:
            check_image_gzip(self.image_gzip)
        except ShardError as err:
            raise LabellingError(str(err)) from None


@dataclass
class RunSummary:
    """What a run did; `seconds` per step are totals over the frames computed in this run."""

    out: Path
    groups: list[int]
    kept: list[int] = field(default_factory=list)
    written: list[int] = field(default_factory=list)
    frames: int = 0
    failures: list[tuple[str, str]] = field(default_factory=list)
    wall_seconds: float = 0.0
    seconds: dict[str, float] = field(default_factory=dict)
    index_path: Path | None = None
    notes: list[str] = field(default_factory=list)  # what the run did that the user must know

    @property
    def low_confidence(self) -> list[tuple[str, str]]:
        """The failures that are frames left out for a depth confidence below min_confidence."""
        return [f for f in self.failures if str(f[1]).startswith(LOW_CONFIDENCE)]

    def as_dict(self) -> dict[str, Any]:
        return {"out": str(self.out), "groups": len(self.groups), "kept": len(self.kept),
                "written": len(self.written), "frames": self.frames, "failed": len(self.failures),
                "low_confidence": len(self.low_confidence),
                "wall_seconds": round(self.wall_seconds, 3),
                "frames_per_second": round(self.frames / self.wall_seconds, 3) if self.wall_seconds else None,
                "step_seconds": {k: round(v, 4) for k, v in self.seconds.items()},
                "index": str(self.index_path) if self.index_path else None, "notes": self.notes}


def _depth_in_main(backend: Any) -> bool:
    """A CUDA backend runs in the main process: CUDA cannot be re-initialised in forked workers."""
    return str(getattr(backend, "device", "cpu")).startswith("cuda")


def run_labelling(manifest: Any, out: str | Path, backend: Any, config: LabelConfig, run: LabelRunConfig,
                  frame_errors: tuple[type[BaseException], ...] = (FrameError,)) -> RunSummary:
    """Label this process's share of `manifest` into shards under `out`; returns the summary.

    manifest: `.rows` (frame_id, drive, split, width, height), `.content_hash`, `.load_frame(i)`;
    backend: `backend(frame) -> DepthResult` with `.name` and `.config()`; frame_errors: exception
    types that fail one frame (recorded) rather than the run.  The run holds the lock of `out`
    (`pipeline.base.run_lock`) throughout: a whole run or an --overwrite excludes every other run of
    `out`, the shares of a split run exclude only themselves.  A run that fails leaves no directory it
    created empty behind.
    KeyboardInterrupt (Ctrl-C) propagates; complete shards stay for the rerun.
    """
    start = time.perf_counter()
    out = Path(out)
    check_writable(out)
    if len(manifest.rows) == 0:
        raise LabellingError("the manifest has no frames")
    created = missing_dirs(out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        with hold_share_locks(out, run.shard_index, run.num_shards, exclusive=run.overwrite), interrupt_guard():
            summary = _run_locked(manifest, out, backend, config, run, frame_errors)
    except RunLocked as err:
        raise LabellingError(str(err)) from None
    except WorkerLost as err:
        raise LabellingError(f"{out}: {err}; complete shards are kept, rerun to resume") from None
    finally:
        remove_if_empty(created)  # only if nothing was written
    summary.wall_seconds = time.perf_counter() - start
    return summary


def _run_locked(manifest: Any, out: Path, backend: Any, config: LabelConfig, run: LabelRunConfig,
                frame_errors: tuple[type[BaseException], ...]) -> RunSummary:
    rows = manifest.rows
    k = run.frames_per_shard
    stage_config = {"labels": config.to_dict(), "depth": {"backend": backend.name, **backend.config()},
                    "shards": {"frames_per_shard": k, "store_depth": run.store_depth, "image_gzip": run.image_gzip,
                               "schema_version": SCHEMA_VERSION},
                    "filter": {"min_confidence": run.min_confidence}}
    chash, mhash = config_hash(hashed_config(stage_config)), manifest.content_hash
    num_groups = math.ceil(len(rows) / k)
    groups = [g for g in range(num_groups) if g % run.num_shards == run.shard_index]
    idle = idle_tasks_note(run.num_shards, num_groups, len(rows), k)
    part_name = part_index_name(run.shard_index, run.num_shards)
    fingerprint, fhash, frame_ids = FingerprintInputs.of(manifest), frames_hash(manifest), list(map(str, rows["frame_id"]))
    earlier = earlier_failures(out, groups, chash, part_name, _left_to_id(rows))  # before prepare_output drops any
    prepare_output(out, chash, mhash, run.overwrite, groups, num_groups, run.shard_index, run.num_shards, fhash)
    target = target_size([(int(w), int(h)) for w, h in zip(rows["width"], rows["height"])], config)
    summary = RunSummary(out, groups)
    summary.kept, summary.notes = verified_kept(out, groups, chash, mhash, part_name,
                                                GroupInputs(frame_ids, k, fingerprint, fhash, run.retry_failed))
    if idle:
        summary.notes[:0] = [idle] + ([f"task {run.shard_index} has nothing to label"] if not groups else [])
    todo = [g for g in groups if g not in summary.kept]
    columns = [c for c in ("frame_id", "drive", "split", "left") if c in rows.columns]
    records = [{c: str(v) for c, v in zip(columns, r)} for r in rows[columns].itertuples(index=False)]
    for i in _scored_rows(rows, k, run.score_per_shard):
        records[i]["score"] = True
    work = FrameWork(manifest.load_frame, backend, records, config, target, run.store_depth, frame_errors,
                     scorer=DepthScorer(backend.name, run.score_sgbm), image_gzip=run.image_gzip,
                     min_confidence=run.min_confidence, fingerprint=fingerprint)
    attrs = {"config": stage_config, "config_hash": chash, "manifest_hash": mhash, "depth_backend": backend.name,
             **({"frames_hash": fhash} if fhash else {})}
    indices = [i for g in todo for i in range(g * k, min((g + 1) * k, len(rows)))]
    with tqdm(total=len(indices), unit="frame", disable=not run.progress, desc="labels") as bar:
        with outcomes(work, indices, run.workers, run.depth_in_main or _depth_in_main(backend)) as stream:
            for g in todo:
                _write_group(out, g, k, len(rows), stream, attrs, target, config, run, summary, bar)
    summary.seconds = {s: summary.seconds.get(s, 0.0) for s in (*STEPS, "write")}
    skipped = [[str(p), f"skipped by the scan: {r}"] for p, r in getattr(manifest, "skipped", [])]
    summary.failures = [*map(tuple, skipped), *_failures_of(out, groups)]
    try:
        if run.num_shards == 1:
            _refuse_empty_run(out, groups, summary.failures)
        summary.index_path = _finish(out, groups, stage_config, chash, mhash, target, config, run, num_groups, skipped,
                                     fhash)
    except OSError as err:
        path = user_path(err.filename, out / INDEX_NAME)
        raise LabellingError(f"{path}: cannot write ({write_cause(err)}); rerun to resume") from None
    summary.notes += retry_notes(earlier, summary.written, summary.failures, frame_ids, k, run.retry_failed)
    return summary


def _left_to_id(rows: Any) -> dict[str, str]:
    """Left image path -> frame id of the manifest's rows (empty without a `left` column)."""
    return dict(zip(map(str, rows["left"]), map(str, rows["frame_id"]))) if "left" in rows.columns else {}


def hashed_config(stage_config: Any) -> Any:
    """What the run's config hash covers: the stage config without the depth checkpoint's path
    (`checkpoint` keys), whose `checkpoint_sha256` already names the file by its content.  So
    `--checkpoint sn/stereonet.pt` and the same file's absolute path (Slurm tasks started from other
    folders) resume each other's shards, and another file at the same path does not.  (Runs written
    before this hashed the path too: resuming one needs --overwrite once.)"""
    if isinstance(stage_config, dict):
        return {k: hashed_config(v) for k, v in stage_config.items()
                if not (k == "checkpoint" and "checkpoint_sha256" in stage_config)}
    if isinstance(stage_config, list):
        return [hashed_config(v) for v in stage_config]
    return stage_config


def _refuse_empty_run(out: Path, groups: list[int], failures: list[tuple[str, str]]) -> None:
    """A run in which no frame could be labelled writes no 0-frame shards and no index: only
    failures.csv, which says why.  (A split run's share may be empty while the others are not.)"""
    if any((shard_status(out / shard_name(g)) or {}).get("num_frames", 0) for g in groups):
        return
    for g in groups:
        (out / shard_name(g)).unlink(missing_ok=True)
    with atomic_path(out / "failures.csv") as tmp:
        tmp.write_text(_failures_csv(failures))
    first = f"; first: {failures[0][0]}: {failures[0][1]}" if failures else ""
    raise LabellingError(f"no frame could be labelled ({len(failures)} failed{first}); "
                         f"every reason is in {out / 'failures.csv'}")


def _scored_rows(rows: Any, k: int, per_shard: int) -> list[int]:
    """Manifest positions of the first `per_shard` frames with GT (column has_gt; every frame when
    the rows have no such column) of each shard group of k frames."""
    has_gt = rows["has_gt"].tolist() if "has_gt" in rows else [True] * len(rows)
    picked, per_group = [], collections.Counter()
    for i, gt in enumerate(has_gt):
        if gt and per_group[i // k] < per_shard:
            per_group[i // k] += 1
            picked.append(i)
    return picked



def _write_group(out: Path, g: int, k: int, n: int, stream: Iterator[FrameOutcome], attrs: dict,
                 target: tuple[int, int], config: LabelConfig, run: LabelRunConfig, summary: RunSummary,
                 bar: tqdm) -> None:
    """Consume group g's outcomes from the ordered stream into shard g (renamed into place on success).

    A write error (disk full) becomes one LabellingError naming the shard; its temp file is gone.
    """
    path = out / shard_name(g)
    try:
        _fill_shard(path, g, k, n, stream, attrs, target, config, run, summary, bar)
    except OSError as err:
        if err.filename and user_path(err.filename, path) != path:
            raise  # not the shard's own file: not a write error of this run
        raise LabellingError(f"{path}: cannot write ({write_cause(err)}); complete shards are kept, "
                             "rerun to resume") from None
    summary.written.append(g)


def _fill_shard(path: Path, g: int, k: int, n: int, stream: Iterator[FrameOutcome], attrs: dict,
                target: tuple[int, int], config: LabelConfig, run: LabelRunConfig, summary: RunSummary,
                bar: tqdm) -> None:
    failures: list[list[str]] = []
    scores: list[list] = []  # [frame_id, score row] of the group's frames with GT
    confidences: list[list] = []  # [frame_id, {"confidence", "terms"}] of the group's frames that have one
    inputs: list[list] = []  # [frame_id, input fingerprint] of every frame of the group (labelled or failed)
    width, height = target
    writer = ShardWriter(path, height=height, width=width, num_levels=config.num_levels,
                         attrs=attrs, store_depth=run.store_depth, image_gzip=run.image_gzip)
    with writer:
        for _ in range(g * k, min((g + 1) * k, n)):
            outcome = next(stream)
            inputs.append([outcome.frame_id, outcome.inputs])
            for step, sec in outcome.seconds.items():
                summary.seconds[step] = summary.seconds.get(step, 0.0) + sec
            tick = time.perf_counter()
            if outcome.confidence is not None:
                confidences.append([outcome.frame_id, outcome.confidence])
            if outcome.frame is None:
                failures.append([outcome.frame_id, outcome.error])
            else:
                writer.add(outcome.frame)
                summary.frames += 1
                if outcome.scores:
                    scores.append([outcome.frame_id, outcome.scores])
            summary.seconds["write"] = summary.seconds.get("write", 0.0) + time.perf_counter() - tick
            bar.update(1)
        writer.attrs["failures"] = failures
        writer.attrs["depth_scores"] = scores
        writer.attrs["depth_confidence"] = confidences
        if inputs and all(fp is not None for _fid, fp in inputs):
            writer.attrs["input_files"] = inputs  # what a resume compares (pipeline.labelling.fingerprints)
        tick = time.perf_counter()
    summary.seconds["write"] = summary.seconds.get("write", 0.0) + time.perf_counter() - tick


def _failures_of(out: Path, groups: list[int]) -> list[tuple[str, str]]:
    """(frame_id, reason) recorded in the shards of `groups`, in manifest order."""
    found = []
    for g in groups:
        attrs = shard_status(out / shard_name(g)) or {}
        found.extend((fid, reason) for fid, reason in attrs.get("failures", []))
    return found


def _failures_csv(failures: list[tuple[str, str]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["frame_id", "reason"])
    writer.writerows(failures)
    return buffer.getvalue()


def _finish(out: Path, groups: list[int], stage_config: dict, chash: str, mhash: str,
            target: tuple[int, int], config: LabelConfig, run: LabelRunConfig, num_groups: int,
            skipped: list[list[str]], fhash: str | None = None) -> Path:
    """Write this process's part index (and, for an unsplit run, failures.csv and index.json).  A part
    lists its own shards and their frame count, as index.json does for the run, so that `verify`
    checks a folder of parts the way it checks a merged one."""
    entries = [index_entry(out / shard_name(g)) for g in groups]
    part = {
        "schema_version": SCHEMA_VERSION, "qseg_version": __version__, "config_hash": chash,
        "manifest_hash": mhash, "config": stage_config, "image_width": target[0], "image_height": target[1],
        "num_levels": config.num_levels, "frames_per_shard": run.frames_per_shard, "num_groups": num_groups,
        "num_shards": run.num_shards, "shard_index": run.shard_index, "groups": groups,
        "shards": entries, "num_frames": sum(e["frames"] for e in entries),
        "failures": [list(f) for f in _failures_of(out, groups)], "skipped": skipped,
        **({"frames_hash": fhash} if fhash else {}),
    }
    path = write_index(out, part, part_index_name(run.shard_index, run.num_shards))
    if run.num_shards == 1:
        return merge_index(out)
    return path


def summarize_confidence(rows: list[list[Any]], min_confidence: float) -> dict[str, Any] | None:
    """index.json's `depth_confidence` from the shards' [frame_id, {"confidence", "terms"}] rows:
    min_confidence, frames (with a confidence), kept / dropped (below min_confidence), mean and min
    of the kept frames, and `frames_confidence` {frame_id: confidence} of every frame; None when no
    frame has one (shards written before the confidence existed)."""
    if not rows:
        return None
    values = {fid: float(c["confidence"]) for fid, c in rows}
    kept = [v for v in values.values() if v >= min_confidence]
    return {"min_confidence": min_confidence, "frames": len(values), "kept": len(kept),
            "dropped": len(values) - len(kept), "mean": float(sum(kept) / len(kept)) if kept else None,
            "min": min(kept) if kept else None, "frames_confidence": dict(sorted(values.items()))}


def merge_index(directory: str | Path) -> Path:
    """Join `index-*-of-M.json` parts into failures.csv and then index.json; returns its path."""
    out = Path(directory)
    parts = [read_index(out, p.name) for p in sorted(out.glob("index-*-of-*.json"))]
    if not parts:
        raise LabellingError(f"{out}: no index-*-of-*.json parts to merge")
    first = parts[0]
    for p in parts:
        for key in ("config_hash", "manifest_hash", "num_shards", "num_groups"):
            if p.get(key) != first.get(key):
                raise LabellingError(f"{out}: index part {p.get('shard_index')} of {p.get('num_shards')} has a "
                                     f"different {key} ({p.get(key)} vs {first.get(key)})")
    # only the parts of tasks that got a shard group (with M > groups, tasks groups..M-1 got none)
    missing = missing_parts({p["shard_index"] for p in parts}, first["num_shards"], first["num_groups"])
    if missing:
        raise LabellingError(f"{out}: {missing_text(missing)}; each is written by its task "
                             f"(`labels ... --num-shards {first['num_shards']} --shard-index I`) when it finishes")
    shards = sorted((s for p in parts for s in p["shards"]), key=lambda s: s["file"])
    if len(shards) != first["num_groups"]:
        raise LabellingError(f"{out}: the parts list {len(shards)} shards, the run has {first['num_groups']}")
    for s in shards:
        if not (out / s["file"]).is_file():
            raise LabellingError(f"{out / s['file']}: listed in an index part but missing")
    # Every part saw the same scan, so the scan's skips are taken once.
    failures = first.get("skipped", []) + sorted((f for p in parts for f in p["failures"]), key=lambda f: f[0])
    with atomic_path(out / "failures.csv") as tmp:
        tmp.write_text(_failures_csv(failures))
    keep = ("schema_version", "qseg_version", "config_hash", "manifest_hash", "config", "image_width",
            "image_height", "num_levels", "frames_per_shard")
    # Scores come from the shards themselves, so kept shards of a resumed run count too.
    scores = [row for s in shards for row in (shard_status(out / s["file"]) or {}).get("depth_scores", [])]
    depth_scores = summarize_scores(scores, first["config"]["depth"]["backend"])
    confidences = [row for s in shards for row in (shard_status(out / s["file"]) or {}).get("depth_confidence", [])]
    min_confidence = first["config"].get("filter", {}).get("min_confidence", 0.0)
    index = {**{k: first[k] for k in keep}, **({"frames_hash": first["frames_hash"]} if "frames_hash" in first else {}),
             "num_frames": sum(s["frames"] for s in shards),
             "num_failures": len(failures), "shards": shards, "depth_scores": depth_scores,
             "depth_confidence": summarize_confidence(confidences, min_confidence),
             "quality_gates": [g.to_dict() for g in labels_gates(depth_scores)]}
    return write_index(out, index)  # last: the commit of the whole run
