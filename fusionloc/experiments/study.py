"""`fusionloc study`: how depth quality changes localisation accuracy.

For each depth condition the dataset is made once from the source dataset's ideal depth
(`simloc degrade`, or `simloc render --sensor stereo` with the source's own settings, so
poses and colour are the same), then every model is trained on the same budget and seed(s)
and evaluated on the test split: one row per (model, condition, labels, seed) in results.csv,
tables with 95 % confidence intervals and paired differences to `--reference` in results.md,
a plot in results.png (fusionloc.experiments.study_results). Finished cells are kept when a
killed study is run again; `--shard I/N` runs every N-th cell (a Slurm job array) and
`--collect OUT` writes the tables from the finished cells.

Conditions: `NAME[@NOISE_SCALE][:EFFECT=off[,EFFECT=off...]][:near][:profile=PATH]`, e.g. `ideal`,
`kinect_v1@2`, `kinect_v1@1:shadows=off`, `kinect_v1:profile=redkitchen.json` (a sensor profile from
`simloc calibrate --recording`, also written `kinect_v1@profile=redkitchen.json`), `blur11`, `stereo`;
a dose axis `kinect_v1@0,0.5,1,2,4,8`. Labels (`--labels exact,drift:5cm,2deg`): training poses exact or
drifting smoothly (fusionloc.experiments.labels); the test poses are always exact.
`--refine icp` adds the errors after ICP against a map of each condition's training frames.

On a real recording (`--twin TWIN.ply`, fusionloc.experiments.study_twin): `real` is the dataset as
captured, `twin:SPEC` (SPEC in the grammar above: `twin:ideal`, `twin:kinect_v1@2`,
`twin:kinect_v1:profile=PATH`, `twin:stereo`) keeps every frame's colour and pose and takes its depth
from the twin drawn at that pose through that sensor; ICP then aligns to the twin itself.
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
import re
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fusionloc.data.checks import check_output_dir, check_record
from fusionloc.errors import FusionlocError
from fusionloc.evaluation.evaluate import EvalConfig, evaluate
from fusionloc.evaluation.refine import IcpConfig, load_or_build_map
from fusionloc.experiments.labels import LabelCondition, make_label_dataset, parse_labels
from fusionloc.experiments.runs import check_models, train_and_evaluate
from fusionloc.experiments.study_results import METRIC_KEYS, REFINED_KEYS, collect_rows, selection_of, write_results
from fusionloc.experiments.study_twin import make_twin_dataset, read_twin, twin_row
from fusionloc.training.train import TrainConfig
from simloc.format import (
    atomic_write_json,
    list_sequence_frames,
    read_depth_png,
    sequence_dir_name,
    split_sequences,
)
from simloc.format.lock import FolderLockedError, acquire

log = logging.getLogger("fusionloc.experiments.study")

class StudyError(FusionlocError, ValueError):
    pass


@dataclass
class DepthCondition:
    label: str
    sensor: str
    noise_scale: float | None = None
    off: list = field(default_factory=list)
    near_mode: bool = False
    profile: str | None = None  # a sensor profile (simloc calibrate --recording), 'kinect_v1:profile=PATH'
    source: str = "ideal"  # whose depth: "ideal" (the dataset's, degraded), "real" (as captured), "twin"

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.@=-]+", "_", self.label.replace(":", "_").replace(",", "_"))

    @property
    def text(self) -> str:
        """The condition written canonically (parse_condition(c.text) == c)."""
        from simloc.sensors.spec import format_sensor_spec

        if self.source == "real":
            return REAL
        params = {"off": self.off, "near_mode": self.near_mode, "profile": self.profile}
        if self.noise_scale is not None:
            params["noise_scale"] = self.noise_scale
        return (TWIN_PREFIX if self.source == "twin" else "") + format_sensor_spec(self.sensor, params)


REAL = "real"  # the dataset's depth as it is (a real recording's: as captured)
TWIN_PREFIX = "twin:"  # 'twin:SPEC': the digital twin's depth at each frame's pose, through sensor SPEC


def parse_condition(text: str) -> DepthCondition:
    """'kinect_v1@2:shadows=off,grazing=off' -> DepthCondition (grammar: simloc.sensors.spec);
    'real' -> the depth as it is; 'twin:SPEC' -> the twin's depth through sensor SPEC."""
    text = text.strip()
    if text == REAL:
        return DepthCondition(label=REAL, sensor=REAL, source="real")
    if text.startswith(TWIN_PREFIX):
        spec = text[len(TWIN_PREFIX):]
        if spec == REAL or spec.startswith(TWIN_PREFIX) or not spec:
            raise StudyError(f"depth condition {text!r}: expected twin:SENSOR (e.g. twin:ideal, twin:kinect_v1@2, "
                             "twin:kinect_v1:profile=PATH, twin:stereo)")
        cond = _parse_sensor_condition(spec, text)
        cond.label, cond.source = text, "twin"
        return cond
    return _parse_sensor_condition(text, text)


def _parse_sensor_condition(text: str, label: str) -> DepthCondition:
    from simloc.sensors import sensor_names
    from simloc.sensors.spec import parse_sensor_spec

    try:
        name, params = parse_sensor_spec(text)
    except ValueError as e:
        raise StudyError(f"depth condition {label!r}: {e}") from None
    if name not in sensor_names():
        raise StudyError(f"depth condition {label!r}: unknown sensor {name!r}; known: {', '.join(sensor_names())}")
    cond = DepthCondition(label=text, sensor=name, noise_scale=params.get("noise_scale"),
                          off=list(params.get("off", [])), near_mode=bool(params.get("near_mode")),
                          profile=params.get("profile"))
    if cond.profile is not None:  # a missing or malformed profile fails here, before any dataset is made
        from simloc.errors import SimlocError
        from simloc.sensors.profile import read_profile

        try:
            read_profile(cond.profile, name)
        except SimlocError as e:
            raise StudyError(f"depth condition {label!r}: {e}") from None
    if cond.noise_scale is not None and cond.noise_scale < 0:
        raise StudyError(f"depth condition {label!r}: noise scale must be >= 0")
    if name == "stereo" and (cond.noise_scale is not None or cond.off or cond.near_mode):
        raise StudyError(f"depth condition {label!r}: stereo takes no noise scale or effect switches")
    if name == "external":  # its dir=/fn= source cannot be given in a condition: fail before degrading
        raise StudyError(f"depth condition {label!r}: the external sensor needs --sensor-param dir=... or "
                         "fn=..., which a study condition cannot pass; make that dataset with `simloc degrade "
                         "--sensor external --sensor-param dir=PRED` and train on it")
    return cond


def _run(cmd: list[str]) -> None:
    log.info("running %s", " ".join(cmd))
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise StudyError(f"`{' '.join(cmd)}` failed: {p.stderr.strip().splitlines()[-1] if p.stderr else p.returncode}")


def make_condition_dataset(src: Path, cond: DepthCondition, out: Path, workers: int = 2,
                           twin: Path | None = None) -> Path:
    """The source dataset under a depth condition, made once (a finished one is reused); `real` is
    `src` itself, `twin:...` needs `twin` (fusionloc.experiments.study_twin)."""
    if cond.source == "real":
        return src
    if cond.source == "twin":
        if twin is None:
            raise StudyError(f"depth condition {cond.label!r} needs --twin TWIN.ply")
        return make_twin_dataset(src, twin, cond, out.parent, out, workers)
    if _already_ideal(src, cond):
        return src
    manifest = out / "manifest.json"
    if manifest.is_file() and json.loads(manifest.read_text()).get("complete"):
        return out
    simloc = [sys.executable, "-m", "simloc"]
    if cond.sensor == "stereo":  # a second camera must be rendered
        m = json.loads((src / "manifest.json").read_text())
        fps = m["frames_per_sequence"]
        scene = m.get("scene_source") if Path(str(m.get("scene_source", ""))).is_file() else m["scene"]
        cmd = simloc + ["render", "--scene", str(scene), "--frames", str(sum(fps.values())),
                        "--sequences", str(len(m["sequences"])), "--test-sequences", str(len(m["test_sequences"])),
                        "--width", str(m["width"]), "--height", str(m["height"]),
                        "--focal", str(m["camera"]["depth"]["fx"]), "--seed", str(m["seed"]),
                        "--rig", m.get("rig", "registered"), "--sensor", "stereo", "--out", str(out),
                        "--workers", str(workers), "--no-progress"]
        if out.exists():
            cmd.append("--resume")
    else:
        cmd = simloc + ["degrade", "--in", str(src), "--out", str(out), "--sensor", cond.sensor,
                        "--workers", str(workers)]
        if cond.noise_scale is not None:
            cmd += ["--noise-scale", str(cond.noise_scale)]
        if cond.off:
            cmd += ["--off", *cond.off]
        if cond.near_mode:
            cmd.append("--near-mode")
        if cond.profile is not None:
            cmd += ["--sensor-profile", cond.profile]
    _run(cmd)
    return out


def _already_ideal(src: Path, cond: DepthCondition) -> bool:
    """`ideal` on a dataset rendered with the ideal sensor at its default parameters is that
    dataset: degrading it would only copy each depth.ideal.png into depth.png."""
    if cond.sensor != "ideal" or cond.noise_scale is not None or cond.off or cond.near_mode or cond.profile:
        return False
    from simloc.sensors.base import get_sensor

    sensor = json.loads((src / "manifest.json").read_text()).get("sensor") or {}
    return sensor.get("name") == "ideal" and sensor.get("params") == get_sensor("ideal").params()


def valid_depth_fraction(root: Path, split: str = "test", samples: int = 30) -> float:
    frames = [ref.depth_path for s in split_sequences(root, split)
              for ref in list_sequence_frames(root / sequence_dir_name(s), s)]
    pick = np.linspace(0, len(frames) - 1, min(samples, len(frames))).round().astype(int)
    return float(np.mean([(read_depth_png(frames[i]) > 0).mean() for i in pick]))


def parse_shard(text: str | None) -> tuple[int, int]:
    """'2/8' -> (2, 8); None -> (1, 1)."""
    if not text:
        return 1, 1
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m or not 1 <= int(m.group(1)) <= int(m.group(2)):
        raise StudyError(f"--shard {text!r}: expected I/N with 1 <= I <= N (e.g. 3/8)")
    return int(m.group(1)), int(m.group(2))


def _dataset_lock(out: Path, slug: str):
    """Shards of one study make each condition's dataset once: one waits while another makes it
    (the lock file goes when the last holder leaves)."""
    return acquire(out / "datasets", "fusionloc study (making a dataset)", name=f".simloc-{slug}.lock", wait=True)


def _cell_dir(out: Path, cond: DepthCondition, lab: LabelCondition, model: str, seed: int) -> Path:
    name = cond.slug if lab.exact else f"{cond.slug}__labels_{lab.slug}"
    return out / "runs" / name / model / f"seed{seed}"


def check_sources(src: Path, conds: list[DepthCondition], twin: str | Path | None) -> Path | None:
    """What each condition's depth is made from exists, before anything is made: a simloc dataset
    with ideal depth for the sensor conditions; a twin of this recording (checked by read_twin) for
    `twin:...`. Returns the twin's path (None without one)."""
    degraded = [c.label for c in conds if c.source == "ideal"]
    if degraded and not (src / "manifest.json").is_file():
        raise StudyError(f"{src}: not a simloc dataset (no manifest.json), so it has no ideal depth to degrade "
                         f"for {', '.join(repr(c) for c in degraded)}; on a recording write twin:{degraded[0]} "
                         "(the twin's depth through that sensor, with --twin TWIN.ply) or real")
    need = [c.label for c in conds if c.source == "twin"]
    if need and twin is None:
        raise StudyError(f"depth condition {need[0]!r} needs --twin TWIN.ply (a digital twin of --data fused from "
                         "its training frames: simloc reconstruct --data DATA --split train --out TWIN.ply)")
    if twin is None:
        return None
    for split in ("train", "test"):
        split_sequences(src, split)  # a 7-Scenes layout: both split files (DatasetFormatError naming the file)
    read_twin(twin, src)
    return Path(twin)


def run_study(data: str | Path, models: list[str], conditions: list[str], base: TrainConfig, seeds: int = 1,
              out: str | Path = "runs/study", workers_degrade: int = 2, labels: str = "exact",
              reference: str | None = "ideal", refine: str | None = None, shard: str | None = None,
              twin: str | Path | None = None, figures: bool = True) -> Path:
    """Run (or continue) a study, or with `shard` 'I/N' its I-th share of the cells; returns the
    path of results.csv (written when the study is not sharded; see `collect_study`). `figures`
    False: the cells' evaluations write no figures (the study's results.png is written anyway).

    twin: a digital twin of `data` (fusionloc.experiments.study_twin): the source of `twin:...`
    conditions' depth and, with `refine`, the map every condition's ICP aligns to."""
    src = Path(data)
    if not src.is_dir():
        raise StudyError(f"--data {src}: {'not a folder' if src.exists() else 'folder not found'}")
    if seeds < 1:
        raise StudyError(f"--seeds must be at least 1, got {seeds}")
    check_models(models)
    if not conditions:
        raise StudyError("--depth: no depth condition given")
    if refine not in (None, "icp"):
        raise StudyError(f"--refine {refine!r}: expected icp")
    conds = [parse_condition(c) for c in conditions]
    if len({c.slug for c in conds}) != len(conds):
        raise StudyError("depth conditions repeat")
    twin = check_sources(src, conds, twin)
    if reference == "ideal" and "ideal" not in conditions and "twin:ideal" in conditions:
        reference = "twin:ideal"  # on a recording, ideal depth is the twin's
    if reference is not None and reference not in conditions:
        reference = None if reference == "ideal" else reference
        if reference is not None:
            raise StudyError(f"--reference {reference!r} is not one of the --depth conditions {conditions}")
    labs = parse_labels(labels)
    i_shard, n_shard = parse_shard(shard)
    check_output_dir(out)
    out = Path(out)
    spec = {"data": str(src.resolve()), "models": models, "depth": conditions, "labels": [lab.label for lab in labs],
            "reference": reference, "refine": refine, "seeds": seeds, "train": base.to_dict(),
            "twin": str(twin.resolve()) if twin else None}
    spec = json.loads(json.dumps(spec))  # as stored (tuples as lists), to compare with a study.json
    check_same_study(out / "study.json", spec)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "study.json", spec)
    cells = [(c, lab, m, s) for c in conds for lab in labs for m in models for s in range(seeds)]
    mine = [cell for k, cell in enumerate(cells) if k % n_shard == i_shard - 1]
    datasets: dict = {}
    for cond, lab, model, seed in mine:
        key = (cond.slug, lab.slug)
        if key not in datasets:
            with _dataset_lock(out, cond.slug):
                ds = make_condition_dataset(src, cond, out / "datasets" / cond.slug, workers_degrade, twin)
                extra = twin_row(ds) if cond.source == "twin" else {}
                ds = make_label_dataset(ds, lab, out / "datasets" / f"{cond.slug}__labels_{lab.slug}", base.seed)
                icp_map = None
                if refine and twin is not None:
                    icp_map = twin  # every condition aligns to the same map: the twin
                elif refine:
                    name = ds.name if ds.parent == out / "datasets" else cond.slug  # ds may be the source
                    icp_map = out / "datasets" / f"{name}.icp_map.ply"
                    if not icp_map.is_file():
                        load_or_build_map(None, ds, IcpConfig(), None, base.progress).save(icp_map)
            datasets[key] = (ds, valid_depth_fraction(ds), icp_map, extra)
        ds, valid, icp_map, extra = datasets[key]
        run = _cell_dir(out, cond, lab, model, seed)
        with contextlib.ExitStack() as claim:  # a cell is run by one process at a time
            try:
                claim.enter_context(acquire(run, f"fusionloc study (cell {run.relative_to(out)})"))
            except FolderLockedError as e:  # another process runs this cell: leave it to that one
                log.warning("%s: skipped, %s", run.relative_to(out), str(e).split(": ", 1)[-1].split(";")[0])
                continue
            _run_cell(out, run, ds, model, base, seed, cond, lab, valid, refine, icp_map, extra, figures)
        if n_shard == 1:
            write_results(out, collect_rows(out), conditions, models, [lab.label for lab in labs], reference)
    if n_shard == 1:
        write_results(out, collect_rows(out), conditions, models, [lab.label for lab in labs], reference)
    return out / "results.csv"


def _run_cell(out: Path, run: Path, ds: Path, model: str, base: TrainConfig, seed: int, cond: DepthCondition,
              lab: LabelCondition, valid: float, refine: str | None, icp_map: Path | None,
              extra: dict | None = None, figures: bool = True) -> None:
    """Train and evaluate one (condition, labels, model, seed) cell into `run` (a finished one is
    skipped by train_and_evaluate); writes row.json."""
    cfg = copy.deepcopy(base)
    cfg.seed = base.seed + seed
    metrics = train_and_evaluate(ds, model, cfg, run, figures=figures)
    row = {"model": model, "depth": cond.label, "labels": lab.label, "seed": cfg.seed,
           **{k: metrics[k] for k in METRIC_KEYS}, "valid_depth": valid,
           "mean_position_baseline_m": metrics.get("baseline_mean_position_median_translation_m"),
           "frames_test": metrics.get("frames"), "run": str(run.relative_to(out)),
           **selection_of(metrics), **(extra or {})}
    if refine:
        ev = run / "eval_test_icp"
        if (ev / "metrics.json").is_file():
            refined = json.loads((ev / "metrics.json").read_text())
        else:
            refined = evaluate(EvalConfig(data=str(ds), checkpoint=str(run / "best.pt"), split="test",
                                          out=str(ev), device=base.device, workers=base.workers,
                                          progress=base.progress, refine=refine, map=str(icp_map),
                                          figures=figures))
        row.update({k: refined[k] for k in REFINED_KEYS})
    atomic_write_json(run / "row.json", row)


STUDY_FIELDS = {"models": list, "depth": list, "seeds": int}
STUDY_OPTIONAL = {"data": str, "labels": list, "reference": (str, type(None)), "refine": (str, type(None)),
                  "train": dict, "twin": (str, type(None))}


# study.json fields that make two runs into one folder one study (the rest may differ between shards)
SAME_STUDY = ("data", "models", "depth", "labels", "refine", "seeds", "twin")
TRAIN_FREE = ("progress", "workers", "device", "out", "resume", "force", "data", "model")


def check_same_study(path: Path, spec: dict) -> None:
    """Refuse to write a study into a folder that holds another one (other data, models, conditions,
    labels, seeds or training options): its cells and study.json would be mixed."""
    if not path.is_file():
        return
    old = read_study_json(path)
    diff = [k for k in SAME_STUDY if old.get(k) != spec.get(k)]
    ot, nt = old.get("train") or {}, spec.get("train") or {}
    if ot and nt:
        diff += [f"train.{k}" for k in sorted(set(ot) | set(nt)) if k not in TRAIN_FREE and ot.get(k) != nt.get(k)]
    if diff:
        shown = ", ".join(f"{k}: {_get(old, k)!r:.40} -> {_get(spec, k)!r:.40}" for k in diff[:3])
        raise StudyError(f"--out {path.parent} holds another study ({shown}{', ...' if len(diff) > 3 else ''}); "
                         f"a study folder holds one study (its shards give the same options): choose another --out")


def _get(d: dict, key: str):
    for part in key.split("."):
        d = d.get(part) if isinstance(d, dict) else None
    return d


def read_study_json(path: Path) -> dict:
    """study.json, shape-checked: its models, depth conditions and labels lists of names, seeds >= 1."""
    try:
        st = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise StudyError(f"{path}: cannot read the study description ({e})") from None
    check_record(st, str(path), STUDY_FIELDS, STUDY_OPTIONAL, what="a study description (as fusionloc study writes)")
    for key in ("models", "depth", "labels"):
        v = st.get(key, ["exact"])
        if not v or not all(isinstance(x, str) and x for x in v):
            raise StudyError(f"{path}: field {key!r} must be a non-empty list of names, got {v!r:.60}")
    if st["seeds"] < 1:
        raise StudyError(f"{path}: field 'seeds' must be at least 1, got {st['seeds']}")
    return st


def collect_study(out: str | Path, reference: str | None = None) -> Path:
    """`fusionloc study --collect OUT`: the tables and plot from every finished cell of OUT, the
    differences against `reference` (one of the study's conditions; default: the study's own)."""
    out = Path(out)
    spec = out / "study.json"
    if not spec.is_file():
        raise StudyError(f"--collect {out}: no study.json (not a study folder)")
    st = read_study_json(spec)
    rows = collect_rows(out)
    if not rows:
        raise StudyError(f"--collect {out}: no finished cell (runs/**/row.json) yet")
    labels = st.get("labels", ["exact"])
    expected = len(st["depth"]) * len(labels) * len(st["models"]) * int(st["seeds"])
    if len(rows) < expected:
        log.warning("%s: %d of %d cells finished; the tables show those", out, len(rows), expected)
    if reference is not None and reference not in st["depth"]:
        raise StudyError(f"--reference {reference!r} is not one of the study's depth conditions {st['depth']}")
    write_results(out, rows, st["depth"], st["models"], labels, reference or st.get("reference"))
    return out / "results.csv"


DEFAULT_DEPTH = "ideal,kinect_v1@0.5,kinect_v1@1,kinect_v1@2,kinect_v1@4,blur11,stereo"


def split_conditions(text: str) -> list[str]:
    """'ideal,kinect_v1@1:shadows=off,grazing=off,near,blur11' -> conditions. Commas also separate
    a condition's effect list, so a token starts a new condition only when it begins with a sensor
    name; a bare number after a plain NAME@SCALE is the next dose of that sensor ('kinect_v1@0,0.5,1'
    -> kinect_v1@0, kinect_v1@0.5, kinect_v1@1); anything else ('grazing=off', 'near') continues the
    previous condition."""
    from simloc.sensors import sensor_names

    names = set(sensor_names()) | {REAL, TWIN_PREFIX[:-1]}
    out: list[str] = []
    for tok in (t.strip() for t in text.split(",")):
        if not tok:
            continue
        if out and re.fullmatch(r"[0-9]*\.?[0-9]+", tok) and re.fullmatch(r"(twin:)?[A-Za-z0-9_]+@[0-9.]+", out[-1]):
            out.append(f"{out[-1].rsplit('@', 1)[0]}@{tok}")  # a dose axis: kinect_v1@0,0.5,1,2
        elif out and re.split(r"[@:]", tok, maxsplit=1)[0] not in names:
            out[-1] += "," + tok
        else:
            out.append(tok)
    return out
