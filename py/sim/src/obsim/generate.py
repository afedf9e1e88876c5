"""``obsim generate``: scenes, views, candidates, rollouts and labels into npz shards.

One scene (:meth:`SceneGenerator.scene`) is a pure function of the
configuration, the corpus and its seed ``SeedSequence([seed, fold_index,
scene_index])``; its random draws come in a fixed order (object when sampled
uniformly, physics, drop pose, candidates; a gripper family's member comes from the
global index or a stream of its own, :mod:`obsim.family`). MuJoCo runs single-threaded and
every scene starts from ``mj_resetData`` with all sampled parameters written
into the model, so a scene's arrays do not depend on which worker ran it or
what it ran before. Shards are written by the parent process in scene order,
with fixed zip timestamps (:func:`write_npz`), so the bytes are identical
whatever ``--workers`` is.

Resumable: a shard is written to a temporary file and renamed into place, so a
shard file that exists is complete; a rerun skips it. ``--shard i/N`` makes
this process handle the shards whose global index is ``i`` mod ``N`` (global
index: shards numbered fold by fold in the order train, val, cal, test). The
manifest is written once every shard is present.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import sys
import tempfile
import time
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from obdata import dataset as obdata_dataset
from obdata import jsonfloat
from obdata.dataset import CORPUS_VERSION, sha256_file, write_npz
from obsim import family as obsim_family
from obsim.config import FOLD_NAMES, GripperGeometry, SimConfig, load_gripper_geometry, resolve_gripper_path
from obsim.objects import ObjectSpec, load_corpus
from obsim.physics import Physics, sample_physics
from obsim.proposal import Admissible, admissible_from_box, sample_nu
from obsim.rollout import GraspExecutor
from obsim.scene import SceneModel, analytic_state, camera_intrinsics, camera_poses

SCHEMA_VERSION = 1
"""Version of the shard file layout and manifest structure (docs/dataset.md)."""
SCENE_KEYS = (
    "rgb",
    "depth",
    "state",
    "object_id",
    "actions",
    "success",
    "slip",
    "margin",
    "executable",
    "weight",
    "analytic_success",
    "analytic_slip",
    "analytic_miss",
    "lift",
    "object_pose",
    "settle_steps",
    "settle_redraws",
    "unstable",
    "jaws_on_object",
    "pads_closed_on_object",
    "grasp_family",
)
"""Per-scene arrays of a shard, in file order (``cam_K`` and ``cam_T`` follow, once per shard)."""
FAMILY_KEYS = ("gripper", "gripper_id")
"""Per-scene arrays a corpus over a gripper family adds after :data:`SCENE_KEYS`: the scene's
descriptor g (f32 (6,), :data:`obsim.config.GRIPPER_DESCRIPTOR`) and its member index (i16)."""
GRIPPER_DIR = "grippers"
"""A family's corpus folder holds each member's gripper file as ``grippers/member-K.toml``."""


def scene_keys(cfg: SimConfig) -> tuple[str, ...]:
    """The per-scene keys of a shard of this configuration."""
    return SCENE_KEYS + (FAMILY_KEYS if cfg.gripper_family is not None else ())


class GenerateError(RuntimeError):
    """The output folder holds a dataset of another configuration, or a bad ``--shard``."""


@dataclass(frozen=True)
class ShardTask:
    """One shard: its fold, its index within the fold, and its scene range."""

    fold: str
    fold_index: int
    shard_index: int
    global_index: int
    start: int
    stop: int
    global_offset: int
    """Index of the shard's first scene counted over all folds (for ``cycle`` sampling)."""

    def path(self, out: Path) -> Path:
        """Where the shard lives."""
        return out / self.fold / f"shard-{self.shard_index:05d}.npz"


def shard_tasks(cfg: SimConfig) -> list[ShardTask]:
    """Every shard of the configuration, fold by fold."""
    tasks = []
    g = 0
    offset = 0
    for f, fold in enumerate(FOLD_NAMES):
        n = cfg.dataset.folds[fold]
        ss = cfg.dataset.shard_size
        for k in range(math.ceil(n / ss)):
            tasks.append(ShardTask(fold, f, k, g, k * ss, min(n, (k + 1) * ss), offset + k * ss))
            g += 1
        offset += n
    return tasks


def parse_shard(text: str) -> tuple[int, int]:
    """Parses ``i/N`` (0 <= i < N)."""
    try:
        a, b = text.split("/")
        i, n = int(a), int(b)
    except ValueError:
        raise GenerateError(f"--shard must look like i/N, got '{text}'") from None
    if not (n >= 1 and 0 <= i < n):
        raise GenerateError(f"--shard {text}: need 0 <= i < N")
    return i, n


@dataclass(frozen=True)
class SettledScene:
    """A scene after the drop (:meth:`SceneGenerator.settle`): its object, model and executor, the
    sampled physics, the settled object ``qpos`` (7) and step count, the 14-D state with the box fit,
    the admissible set, the number of redraws, and the scene's generator positioned after the drop
    (the candidates are drawn from it next)."""

    object_id: int
    model: SceneModel
    executor: GraspExecutor
    physics: Physics
    qpos: npt.NDArray[np.float64]
    steps: int
    state: npt.NDArray[np.float64]
    box: dict[str, Any]
    rng: np.random.Generator
    admissible: Admissible
    redraws: int
    member: int = 0
    """The scene's gripper-family member (0 without a family): the model's hand and the admissible
    set are this member's (:attr:`SceneGenerator.members`)."""


MODEL_CACHE = 32
"""Compiled :class:`SceneModel` s a :class:`SceneGenerator` keeps (least recently used evicted and
closed). Each holds its MuJoCo model, data and renderer, several MB: 200 family members x 13
objects, all kept, grew a worker past 11 GB. A scene writes all of its physics into the model it
takes, so which models are cached changes no value (and a worker's cache history differs anyway)."""


class SceneGenerator:
    """Generates scenes of one corpus; caches up to :data:`MODEL_CACHE` compiled
    :class:`SceneModel` s, one per (object, member).

    ``gripper_dir``: where a family's member files are written and read (``DIR/grippers`` of a
    corpus; a temporary folder when None). Without a family the one member is the ``gripper`` file.
    ``model_cache``: how many compiled models are kept.
    """

    def __init__(
        self,
        corpus: str,
        cfg: SimConfig,
        specs: list[ObjectSpec] | None = None,
        gripper_dir: str | Path | None = None,
        model_cache: int = MODEL_CACHE,
    ) -> None:
        from outcome_bottleneck import wrench

        if model_cache < 1:
            raise ValueError(f"model_cache must be >= 1, got {model_cache}")
        self.model_cache = model_cache
        self.corpus = corpus
        self.cfg = cfg
        self.specs = specs if specs is not None else load_corpus(corpus)
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        if cfg.gripper_family is None:
            grip_path = resolve_gripper_path(cfg)
            self.grip: GripperGeometry = load_gripper_geometry(grip_path)
            self.wrench_gripper = wrench.Gripper.load(str(grip_path))
            self.members: list[GripperGeometry] = [self.grip]
            self.wrench_grippers: list[Any] = [self.wrench_gripper]
            self.member_paths: list[Path] = [grip_path]
        else:
            if gripper_dir is None:
                self._tmp = tempfile.TemporaryDirectory(prefix="obsim-grippers-")
                gripper_dir = self._tmp.name
            self.member_paths = obsim_family.write_member_files(cfg, gripper_dir)
            loaded = [
                obsim_family.load_member(cfg, p, g)
                for p, g in zip(self.member_paths, obsim_family.family_members(cfg), strict=True)
            ]
            self.members = [g for g, _ in loaded]
            self.wrench_grippers = [w for _, w in loaded]
            self.grip, self.wrench_gripper = self.members[0], self.wrench_grippers[0]
        self._models: OrderedDict[tuple[int, int], tuple[SceneModel, GraspExecutor]] = OrderedDict()

    def model(self, object_id: int, member: int = 0) -> tuple[SceneModel, GraspExecutor]:
        """The cached model and executor of an object with a family member's hand."""
        key = (object_id, member)
        if key in self._models:
            self._models.move_to_end(key)
        else:
            sm = SceneModel(self.specs[object_id], self.cfg, self.members[member])
            self._models[key] = (sm, GraspExecutor(sm))
            while len(self._models) > self.model_cache:
                self._models.popitem(last=False)[1][0].close()
        return self._models[key]

    def scene_rng(self, fold_index: int, scene_index: int) -> np.random.Generator:
        """The scene's generator: ``default_rng(SeedSequence([seed, fold_index, scene_index]))``."""
        return np.random.default_rng(np.random.SeedSequence([self.cfg.dataset.seed, fold_index, scene_index]))

    def settle(self, fold_index: int, scene_index: int, global_index: int) -> SettledScene:
        """The first draws of :meth:`scene` (object, physics, drop) and the settled state, without
        rendering or candidates; the scene's model is left with the scene's physics written in.

        A drop that does not come to rest within ``settle_max_steps``, that MuJoCo flags as
        unstable, or whose fitted box admits no grasp of the gripper is redrawn (physics and drop,
        the object kept) from the same scene generator, at most ``settle_max_redraws`` times; so
        the scene stays a pure function of its seed."""
        cfg = self.cfg
        rng = self.scene_rng(fold_index, scene_index)
        object_id = global_index % len(self.specs) if cfg.dataset.object_sampling == "cycle" else None
        where = f"scene {scene_index} of fold {FOLD_NAMES[fold_index]}"
        member = obsim_family.scene_member(cfg, fold_index, scene_index, global_index)
        return self.settle_stream(rng, object_id, where, member)

    def settle_stream(
        self,
        rng: np.random.Generator | np.random.SeedSequence,
        object_id: int | None,
        where: str = "scene",
        member: int = 0,
    ) -> SettledScene:
        """:meth:`settle` on any generator (the closed loop's scene streams too): the object (drawn
        uniformly from ``rng`` when ``object_id`` is None), then physics and drop, redrawn as
        :meth:`settle` describes; the hand and the admissible set of family member ``member``
        (drawn from no stream: :func:`obsim.family.scene_member` picks it for corpus scenes)."""
        cfg = self.cfg
        if isinstance(rng, np.random.SeedSequence):
            rng = np.random.default_rng(rng)
        if object_id is None:
            object_id = int(rng.integers(len(self.specs)))
        sm, ex = self.model(object_id, member)
        grip = self.members[member]
        for redraws in range(cfg.scene.settle_max_redraws + 1):
            phys = sample_physics(cfg, sm.spec, rng)
            sm.set_physics(phys)
            qpos, steps, ok = sm.drop_and_settle(rng)
            if not ok:
                continue
            state, box = sm.state(qpos, phys)
            adm = admissible_from_box(box, grip, cfg.proposal)
            if adm.families:
                return SettledScene(
                    object_id, sm, ex, phys, qpos, steps, state, box, rng, adm, redraws, member
                )
        gripper = f", gripper member {member}" if cfg.gripper_family is not None else ""
        raise GenerateError(
            f"{where} (object '{sm.spec.name}'{gripper}): no drop came to rest stably with a graspable "
            f"box in {cfg.scene.settle_max_redraws + 1} draws"
        )

    def scene(self, fold_index: int, scene_index: int, global_index: int) -> dict[str, npt.NDArray[Any]]:
        """All arrays of one scene (the per-scene keys of :data:`SCENE_KEYS`, without the leading S axis)."""
        from outcome_bottleneck import wrench

        cfg = self.cfg
        st = self.settle(fold_index, scene_index, global_index)
        object_id, sm, ex, qpos, steps = st.object_id, st.model, st.executor, st.qpos, st.steps
        state, rng = st.state, st.rng
        sm.restore(qpos)
        sm.park_gripper()
        rgb, depth = sm.render_views()
        draws = sample_nu(rng, cfg.proposal.candidates, st.admissible)
        actions, w = draws.actions, draws.weight
        family_kind = np.array([st.admissible.families[int(f)].kind == "side" for f in draws.family])
        results = [ex.rollout(qpos, a) for a in actions]
        grip = self.members[st.member]
        analytic = wrench.evaluate(
            analytic_state(state, grip, cfg)[None], actions[None], self.wrench_grippers[st.member]
        )
        margin = np.nan_to_num(np.asarray(analytic["margin"][0], dtype=np.float64), nan=0.0)
        sm.park_gripper()
        out: dict[str, npt.NDArray[Any]] = {
            "rgb": rgb,
            "depth": depth.astype(np.float16),
            "state": state.astype(np.float32),
            "object_id": np.array(object_id, dtype=np.int16),
            "actions": actions.astype(np.float32),
            "success": np.array([r.success for r in results], dtype=np.uint8),
            "slip": np.array([r.slip_m for r in results], dtype=np.float32),
            "margin": margin.astype(np.float32),
            "executable": np.array([r.executable for r in results], dtype=bool),
            "weight": w.astype(np.float32),
            "analytic_success": np.asarray(analytic["success"][0], dtype=np.uint8),
            "analytic_slip": np.asarray(analytic["slip_m"][0], dtype=np.float32),
            "analytic_miss": np.asarray(analytic["miss"][0], dtype=np.uint8),
            "lift": np.array([r.lift_m for r in results], dtype=np.float32),
            "object_pose": qpos.astype(np.float32),
            "settle_steps": np.array(steps, dtype=np.int32),
            "settle_redraws": np.array(st.redraws, dtype=np.int16),
            "unstable": np.array([r.unstable for r in results], dtype=bool),
            "jaws_on_object": np.array([r.jaws_on_object for r in results], dtype=bool),
            "pads_closed_on_object": np.array([r.pads_closed_on_object for r in results], dtype=bool),
            "grasp_family": family_kind.astype(np.uint8),
        }
        if cfg.gripper_family is not None:
            out["gripper"] = grip.descriptor().astype(np.float32)
            out["gripper_id"] = np.array(st.member, dtype=np.int16)
        return out

    def close(self) -> None:
        """Frees the renderers (and a temporary folder of member files)."""
        for sm, _ in self._models.values():
            sm.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None


def assemble_shard(cfg: SimConfig, scenes: list[dict[str, npt.NDArray[Any]]]) -> dict[str, npt.NDArray[Any]]:
    """Stacks per-scene arrays into a shard and adds the camera arrays."""
    out = {k: np.stack([s[k] for s in scenes]) for k in scene_keys(cfg)}
    out["cam_K"] = np.repeat(camera_intrinsics(cfg)[None], cfg.camera.count, axis=0).astype(np.float32)
    out["cam_T"] = np.stack(camera_poses(cfg)).astype(np.float32)
    return out


# -- worker processes ---------------------------------------------------------

_WORKER: SceneGenerator | None = None


def _init_worker(corpus: str, cfg: SimConfig, gripper_dir: str | None) -> None:
    global _WORKER
    _WORKER = SceneGenerator(corpus, cfg, gripper_dir=gripper_dir)


def _run_scene(args: tuple[int, int, int]) -> dict[str, npt.NDArray[Any]]:
    assert _WORKER is not None
    return _WORKER.scene(*args)


class Progress:
    """A progress line on stderr with scenes and rollouts per second."""

    def __init__(self, total_scenes: int, candidates: int, enabled: bool) -> None:
        self.total = total_scenes
        self.candidates = candidates
        self.enabled = enabled
        self.done = 0
        self.start = time.perf_counter()
        self.last = 0.0
        self.tty = sys.stderr.isatty()

    def update(self, n: int = 1, final: bool = False) -> None:
        """Counts ``n`` finished scenes and redraws at most twice a second."""
        self.done += n
        now = time.perf_counter()
        if not self.enabled or (not final and now - self.last < 0.5 and self.done < self.total):
            return
        self.last = now
        dt = max(now - self.start, 1e-9)
        rate = self.done * self.candidates / dt
        left = (self.total - self.done) * self.candidates / rate if rate > 0 else 0.0
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        line = (
            f"generate [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} scenes"
            f"  {rate:.1f} rollouts/s  eta {left:.0f} s"
        )
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if final or self.done >= self.total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


def _run_info(corpus: str, cfg: SimConfig) -> dict[str, Any]:
    return {
        "schema_version": SCHEMA_VERSION,
        "corpus_version": CORPUS_VERSION,
        "corpus": corpus,
        "config_hash": cfg.hash(),
        "config": cfg.to_dict(),
    }


def _check_out_dir(out: Path, corpus: str, cfg: SimConfig) -> None:
    out.mkdir(parents=True, exist_ok=True)
    run = out / "generate.json"
    info = _run_info(corpus, cfg)
    if run.exists():
        try:
            old = json.loads(run.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise GenerateError(f"{run}: unreadable ({e}); remove the folder to start over") from None
        if old.get("config_hash") != info["config_hash"] or old.get("corpus") != corpus:
            raise GenerateError(
                f"{out} holds a dataset of another configuration or corpus ({old.get('corpus')}, config hash "
                f"{str(old.get('config_hash'))[:12]}); use another --out or remove it"
            )
    else:
        tmp = run.with_name("generate.json.tmp")
        tmp.write_text(jsonfloat.dumps(info, indent=1, sort_keys=True) + "\n")
        os.replace(tmp, run)
    for stale in out.glob("*/shard-*.npz.tmp-*"):
        stale.unlink()


def write_manifest(out: Path, corpus: str, cfg: SimConfig, specs: list[ObjectSpec]) -> Path:
    """Writes ``manifest.json`` (docs/dataset.md) for a complete dataset."""
    import mujoco

    from obsim import __version__

    folds: dict[str, Any] = {}
    for fold in FOLD_NAMES:
        folds[fold] = {"scenes": cfg.dataset.folds[fold], "shards": []}
    for t in shard_tasks(cfg):
        p = t.path(out)
        folds[t.fold]["shards"].append(
            {
                "file": f"{t.fold}/{p.name}",
                "scenes": t.stop - t.start,
                "first_scene": t.start,
                "sha256": sha256_file(p),
            }
        )
    manifest = {
        **_run_info(corpus, cfg),
        "seeds": {
            "base": cfg.dataset.seed,
            "rule": "scene i of fold f: numpy default_rng(SeedSequence([base, f, i])), f = 0..3 for "
            + "/".join(FOLD_NAMES),
        },
        "simulator": {"mujoco": mujoco.__version__, "numpy": np.__version__, "obsim": __version__},
        "objects": [
            {
                "id": i,
                "name": s.name,
                "single_box": s.single_box,
                "material": s.material,
                "collision_geoms": len(s.collision),
            }
            for i, s in enumerate(specs)
        ],
        "views": cfg.camera.count,
        "image_hw": [cfg.camera.height, cfg.camera.width],
        "candidates": cfg.proposal.candidates,
        "folds": folds,
    }
    if cfg.gripper_family is not None:
        paths = obsim_family.write_member_files(cfg, out / GRIPPER_DIR)
        members = [
            obsim_family.load_member(cfg, p, g)[0]
            for p, g in zip(paths, obsim_family.family_members(cfg), strict=True)
        ]
        files = [f"{GRIPPER_DIR}/{p.name}" for p in paths]
        manifest["gripper_family"] = obsim_family.manifest_entry(cfg, members, files)
    return obdata_dataset.write_manifest(out, manifest)


def _scene_args(tasks: list[ShardTask]) -> Iterator[tuple[int, int, int]]:
    for t in tasks:
        for i in range(t.start, t.stop):
            yield (t.fold_index, i, t.global_offset + i - t.start)


def generate(
    corpus: str,
    cfg: SimConfig,
    out: str | Path,
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    progress: bool = True,
) -> dict[str, Any]:
    """Generates (or resumes) a dataset; returns a summary dict.

    ``shard = (i, N)`` restricts this call to the shards with global index
    ``i`` mod ``N``. The manifest is written when every shard is present.
    """
    if workers < 1:
        raise GenerateError(f"--workers must be >= 1, got {workers}")
    specs = load_corpus(corpus)
    out_dir = Path(out)
    _check_out_dir(out_dir, corpus, cfg)
    gripper_dir: str | None = None
    if cfg.gripper_family is not None:
        gripper_dir = str(out_dir / GRIPPER_DIR)
        obsim_family.write_member_files(cfg, gripper_dir)
    mine = [t for t in shard_tasks(cfg) if t.global_index % shard[1] == shard[0]]
    todo = [t for t in mine if not t.path(out_dir).exists()]
    n_scenes = sum(t.stop - t.start for t in todo)
    bar = Progress(n_scenes, cfg.proposal.candidates, progress)
    t0 = time.perf_counter()
    if todo:
        if workers == 1:
            gen = SceneGenerator(corpus, cfg, specs, gripper_dir=gripper_dir)
            results: Iterator[dict[str, npt.NDArray[Any]]] = (gen.scene(*a) for a in _scene_args(todo))
            pool = None
        else:
            ctx = multiprocessing.get_context("spawn")
            pool = ctx.Pool(workers, initializer=_init_worker, initargs=(corpus, cfg, gripper_dir))
            results = pool.imap(_run_scene, _scene_args(todo), chunksize=1)
        try:
            for t in todo:
                scenes = []
                for _ in range(t.stop - t.start):
                    scenes.append(next(results))
                    bar.update()
                write_npz(t.path(out_dir), assemble_shard(cfg, scenes), cfg.dataset.compress)
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
            else:
                gen.close()
        bar.update(0, final=True)
    elapsed = time.perf_counter() - t0
    complete = all(t.path(out_dir).exists() for t in shard_tasks(cfg))
    manifest = write_manifest(out_dir, corpus, cfg, specs) if complete else None
    return {
        "scenes_generated": n_scenes,
        "shards_written": len(todo),
        "shards_skipped": len(mine) - len(todo),
        "seconds": elapsed,
        "rollouts_per_s": n_scenes * cfg.proposal.candidates / elapsed if n_scenes and elapsed > 0 else 0.0,
        "complete": complete,
        "manifest": str(manifest) if manifest else None,
    }
