"""Evaluations cached on disk, so that tables rebuild without the checkpoints or the compute.

    summary, csv_path = evaluate_cached(ref_or_path, "5H2O", cases=1000)
    result = lookup(ref_or_path, EvalSettings.of("5H2O", humans_after_goal="stop"))

An entry is the per-case CSV and the JSON that `herdrl.evaluation.evaluate.write_results` writes, named
`<sha>_<scenario>_<profile>_<backend>_<humans after goal>_<phase><first>-<last>[...].csv` under
`data/results/cache/` (committed; HERDRL_CACHE_DIR moves it, and HERDRL_CACHE_READ adds
folders, os.pathsep-separated, that are read but never written: exploratory runs of
`herdrl.repro.reproduce` write to the git-ignored `results/cache/` and still read the committed
cache). The key is the checkpoint's content hash (`herdrl.policies.checkpoints.content_hash`: the first
16 hex digits of the sha256 of its tensors and its meta less `source`, so a re-import from
another folder keeps it; index.json records the scheme as `hash_scheme`) plus scenario,
observation profile, ORCA backend,
humans-after-goal setting, phase and case range; ST2 under the authors' profile keeps its
dropout on at test time, so its key adds the torch seed and the number of environments (both
change which dropout masks a case sees).

`index.json` maps (method, variant, source[, seed]) to the hash of the checkpoint last seen
there, with its metadata. A fresh clone has no checkpoint files (the authors' are not
committed, ours are large), so a row is found through the index and served from the committed
entry, labelled as cached. A request for fewer cases than an entry holds is served from the
entry's first rows (for deterministic policies exactly what a fresh run of those cases gives).

Multi-robot HeR/HoR(-nocate) split their input rows by position into the trained numbers of
humans and other robots (reference §9.8); the authors' code cannot run them on other counts. Their
weights do not depend on the counts, though (one GraphConv per edge type, shared by all nodes,
the same 8 edge types while humans > 1 and other robots > 1), so for another scenario the
network is rebuilt for that scenario's counts and the same state dict loaded strictly
(herdrl.policies.loader.load_policy owns that rule); the entry's JSON then records
`rebuilt_for` and `trained_on`.
"""
from __future__ import annotations

import csv
import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

from herdrl.models import POSITIONAL
from herdrl.policies import registry
from herdrl.policies.checkpoints import HASH_SCHEME
from herdrl.policies.registry import ROOT, CheckpointRef
from herdrl.sim.config import Scenario
from herdrl.sim.metrics import EpisodeRecord, summarize
from herdrl.sim.settings import EvalSettings
from herdrl.util.atomic import atomic_write, atomic_write_text
from herdrl.util.cores import available_cores, check_threads
from herdrl.util.memory import keep_freed_memory
from herdrl.util.paths import portable_path, scrub
from herdrl.util.provenance import machine

DEFAULT_CACHE_DIR = ROOT / "data" / "results" / "cache"
LOCAL_CACHE_DIR = ROOT / "results" / "cache"  # exploratory runs (git-ignored)
INDEX_NAME = "index.json"
MIGRATE_COMMAND = "python scripts/migrate_cache_keys.py"
POSITIONAL_MULTI = POSITIONAL  # the multi models load_policy rebuilds for a scenario's counts
NUM_ENVS = 100  # the environments the committed results were run with


class NotAvailable(FileNotFoundError):
    """Neither the checkpoint nor a cached result exists; the message names the command."""


class NotComputed(NotAvailable):
    """The checkpoint is here but the result is not cached and compute=False."""


class LegacyCache(RuntimeError):
    """A cache keyed by checkpoint file hashes (before HASH_SCHEME): migrate it first."""


def cache_dir() -> Path:
    """Where results are written (and read first): HERDRL_CACHE_DIR, else the committed
    data/results/cache/."""
    env = os.environ.get("HERDRL_CACHE_DIR")
    return Path(env) if env else DEFAULT_CACHE_DIR


def read_dirs() -> list[Path]:
    """The folders results are read from: cache_dir() first, then those of HERDRL_CACHE_READ
    (os.pathsep-separated; read only)."""
    dirs = [cache_dir()]
    for text in os.environ.get("HERDRL_CACHE_READ", "").split(os.pathsep):
        if text and Path(text) not in dirs:
            dirs.append(Path(text))
    return dirs


def checkpoint_hash(path) -> str:
    """The checkpoint's content hash (herdrl.policies.checkpoints.content_hash): its weights and meta,
    not where it was imported from nor torch's file layout."""
    from herdrl.policies.checkpoints import content_hash, read_checkpoint

    return content_hash(read_checkpoint(path))


def file_hash(path) -> str:
    """First 16 hex digits of the sha256 of the file's bytes (the cache key before
    HASH_SCHEME; scripts/migrate_cache_keys.py maps those keys)."""
    digest = hashlib.sha256()
    with Path(path).open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()[:16]


def stochastic(method: str, profile: str) -> bool:
    """ST2 under the authors' profile keeps dropout on at test time."""
    return method == "st2" and profile == "authors"


# the dropout masks a stochastic policy is evaluated with here: load_policy's default
# (herdrl.policies.loader), fast_dropout's hashed masks through the compiled forward. Entries
# made before it (torch's Bernoulli masks) have dropout None in their key; a lookup that finds
# no hashed entry serves such an entry (another draw of the same policy, labelled by its key)
# instead of recomputing it.
STOCHASTIC_MASKS = "hashed"


def mask_fallbacks(dropout: str | None) -> tuple[str | None, ...]:
    """The dropout masks whose entries serve a key made with `dropout`, best first: its own,
    then torch's (None). Used by this cache and by the rollout cache (repro.trajectories)."""
    return (dropout,) if dropout is None else (dropout, None)


def key_dropout(masks: str | None) -> str | None:
    """A key's dropout field for a policy's LoadedPolicy.dropout_masks: None for torch's
    masks ('torch') or for a deterministic policy (None)."""
    return None if masks in (None, "torch") else masks


@dataclass(frozen=True)
class CacheKey:
    checkpoint: str  # 16 hex digits
    scenario: str
    profile: str
    backend: str
    humans_after_goal: str
    phase: str
    first: int
    cases: int
    torch_seed: int | None = None  # stochastic policies only
    num_envs: int | None = None  # stochastic policies only
    dropout: str | None = None  # stochastic policies: "hashed" masks; None: torch's masks

    @classmethod
    def of(cls, checkpoint: str, settings: EvalSettings, profile: str, *,
           torch_seed: int | None = None, num_envs: int | None = None,
           dropout: str | None = None) -> CacheKey:
        """The key of `settings` for a checkpoint hash and profile (torch seed, number of
        environments and dropout masks: stochastic policies only). The stored form (asdict,
        the stem) keeps the scenario as its string."""
        return cls(checkpoint, str(settings.scenario), profile, settings.backend,
                   settings.humans_after_goal, settings.phase, settings.first, settings.cases,
                   torch_seed, num_envs, dropout)

    @property
    def stem(self) -> str:
        last = self.first + self.cases - 1
        stem = (f"{self.checkpoint}_{self.scenario}_{self.profile}_{self.backend}_"
                f"{self.humans_after_goal}_{self.phase}{self.first}-{last}")
        if self.torch_seed is not None:
            stem += f"_seed{self.torch_seed}_envs{self.num_envs}"
        if self.dropout is not None:
            stem += f"_{self.dropout}"
        return stem

    def covers(self, other: CacheKey) -> bool:
        """True if this entry holds every case `other` asks for under the same settings."""
        same = replace(self, first=other.first, cases=other.cases) == other
        return same and self.first <= other.first and \
            other.first + other.cases <= self.first + self.cases


def read_records(path) -> list[EpisodeRecord]:
    """The rows of a per-case CSV written by write_results, as EpisodeRecords."""
    kinds = {"case": int, "seed": int, "steps": int, "discomfort_steps": int,
             "discomfort_count": int, "status": str}
    with Path(path).open(newline="") as fh:
        return [EpisodeRecord(**{k: kinds.get(k, float)(v) for k, v in row.items()})
                for row in csv.DictReader(fh)]


@dataclass
class Result:
    """One evaluation as the tables need it."""

    key: CacheKey
    records: list[EpisodeRecord]
    summary: dict
    path: Path  # the entry's per-case CSV (it may hold more cases than `key`)
    meta: dict  # the entry's JSON
    origin: str  # "computed" (this call ran it) or "cache"

    @property
    def subset(self) -> bool:
        return len(self.records) != self.meta.get("cases", len(self.records))

    @property
    def label(self) -> str:
        """How this call got the result: 'cached' or 'evaluated now' (for progress logs)."""
        return self._with_cases("cached" if self.origin == "cache" else "evaluated now")

    @property
    def stored_label(self) -> str:
        """'cached' whichever way this call got it: a computed result is in the cache too.
        Tables use this, so that a table is the same whether or not its build computed it."""
        return self._with_cases("cached")

    def _with_cases(self, text: str) -> str:
        if self.subset:
            text += f", first {len(self.records)} of {self.meta['cases']} cases"
        return text


# -- the index: (method, variant, source[, seed]) -> checkpoint hash -------------------------

def index_key(method: str, variant: str, source: str, seed: int | None = None) -> str:
    return f"{method}/{variant}/{source}" + (f"/seed{seed}" if seed is not None else "")


def _read_one_index(directory: Path) -> dict:
    path = Path(directory) / INDEX_NAME
    if not path.is_file():
        return {"checkpoints": {}, "entries": {}}
    data = json.loads(path.read_text())
    data.setdefault("checkpoints", {})
    data.setdefault("entries", {})
    return data


def read_index(directory: Path | None = None) -> dict:
    """The index of `directory`; without one, the index of every folder of read_dirs()
    merged (the first folder that names a checkpoint or entry wins)."""
    if directory is not None:
        return _read_one_index(directory)
    merged = {"checkpoints": {}, "entries": {}}
    for folder in reversed(read_dirs()):
        data = _read_one_index(folder)
        merged["checkpoints"].update(data["checkpoints"])
        merged["entries"].update(data["entries"])
    return merged


def legacy(directory: Path) -> bool:
    """Whether `directory`'s index keys checkpoints by file hash (before HASH_SCHEME)."""
    data = _read_one_index(directory)
    return bool(data["checkpoints"]) and data.get("hash_scheme") != HASH_SCHEME


def _require_current(directories) -> None:
    old = [d for d in directories if legacy(d)]
    if old:
        raise LegacyCache(f"{', '.join(portable_path(d) for d in old)}: results keyed by "
                          "checkpoint file hashes (before the content hash "
                          f"{HASH_SCHEME}); run {MIGRATE_COMMAND} first")


def _write_json_atomic(path: Path, data: dict) -> None:
    """`data` as the cache's JSON (sorted keys, indent 1), written by herdrl.util.atomic."""
    atomic_write_text(path, json.dumps(data, indent=1, sort_keys=True, default=float) + "\n")


def _relative(path: Path) -> str:
    """A path as the cache's files record it (herdrl.util.paths: never the machine's)."""
    return portable_path(Path(path).resolve())


def _register(directory: Path, ikey: str | None, sha: str, path: Path, meta: dict,
              entry: CacheKey | None = None) -> None:
    """Add to index.json under the folder's lock: processes evaluating at the same time (a
    campaign's workers, scripts) each read, change and replace the whole index."""
    from herdrl.util.atomic import folder_lock

    with folder_lock(directory):
        _register_locked(directory, ikey, sha, path, meta, entry)


def _register_locked(directory: Path, ikey: str | None, sha: str, path: Path, meta: dict,
                     entry: CacheKey | None) -> None:
    _require_current([directory])
    index = read_index(directory)
    index["hash_scheme"] = HASH_SCHEME
    if ikey is not None:
        info = {"sha256_16": sha, "path": _relative(path),
                "meta": scrub({k: meta.get(k) for k in ("method", "variant", "humans",
                                                        "other_robots", "profile", "source")})}
        old = index["checkpoints"].get(ikey)
        if old and {k: old.get(k) for k in info} == info and entry is None:
            return
        index["checkpoints"][ikey] = info
    if entry is not None:
        index["entries"][entry.stem] = {"checkpoint": ikey, **asdict(entry)}
    _write_json_atomic(directory / INDEX_NAME, index)


# -- which checkpoints exist: files (through the registry) and the index ---------------------

@dataclass(frozen=True)
class Known:
    """A checkpoint that either exists here or has cached results (or both)."""

    method: str
    variant: str
    source: str
    seed: int | None
    sha: str
    path: Path | None  # None: the file is not here; only cached results can be used
    meta: dict

    @property
    def index_key(self) -> str:
        return index_key(self.method, self.variant, self.source, self.seed)

    @property
    def label(self) -> str:
        text = registry.SOURCE_LABELS[self.source]
        return text + (f" seed {self.seed}" if self.seed is not None else "")


def _read_meta(path: Path) -> dict:
    from herdrl.policies.checkpoints import read_checkpoint

    return dict(read_checkpoint(path)["meta"])


def _hash_and_meta(path: Path) -> tuple[str, dict]:
    from herdrl.policies.checkpoints import content_hash, read_checkpoint

    payload = read_checkpoint(path)
    return content_hash(payload), dict(payload["meta"])


def known_checkpoints(method: str, variant: str, source: str) -> list[Known]:
    """Checkpoints of (method, variant, source): the files the registry finds, else the
    checkpoints of the index (those with cached results; ours: one per seed). The index is
    written when a result is cached, not here."""
    refs = registry.find(method, variant, source)  # HERDRL_RUNS_DIR / _AUTHORS_DIR honoured
    found = []
    for ref in refs:
        sha, meta = _hash_and_meta(ref.path)
        found.append(Known(method, variant, source, ref.seed, sha, ref.path, meta))
    if found:
        return found
    prefix = index_key(method, variant, source)
    for ikey, info in sorted(read_index()["checkpoints"].items()):
        rest = ikey[len(prefix):] if ikey.startswith(prefix) else None
        if rest == "" or (rest and rest.startswith("/seed") and rest[5:].isdigit()):
            seed = int(rest[5:]) if rest else None
            found.append(Known(method, variant, source, seed, info["sha256_16"], None,
                               dict(info["meta"])))
    return sorted(found, key=lambda k: -1 if k.seed is None else k.seed)


# -- lookup / evaluation --------------------------------------------------------------------

def _entries(directory: Path, sha: str):
    for path in sorted(Path(directory).glob(f"{sha}_*.json")):
        try:
            meta = json.loads(path.read_text())
            key = CacheKey(**meta["cache_key"])
        except (ValueError, KeyError, TypeError):
            continue  # a half-written or foreign file
        if path.with_suffix(".csv").is_file():
            yield key, path, meta


def _find_entry(directories, key: CacheKey):
    """The entry of exactly `key` in the first folder that has one, else the smallest entry
    covering it (earlier folders first on a tie)."""
    best = None
    for directory in directories:
        for entry, path, meta in _entries(directory, key.checkpoint):
            if entry == key:
                return entry, path, meta
            if entry.covers(key) and (best is None or entry.cases < best[0].cases):
                best = entry, path, meta
    return best


def _compute(path: Path, key: CacheKey, settings: EvalSettings, directory: Path,
             ikey: str | None, progress: bool, num_envs: int, torch_seed: int,
             threads: int) -> Result:
    import torch

    from herdrl.evaluation.evaluate import write_results
    from herdrl.policies.loader import load_policy
    from herdrl.sim.rollout import run_episodes
    from herdrl.sim.scenarios import case_seed, generate_case
    from herdrl.util.provenance import git_revision

    git_revision()  # the code version loaded now is what the result file names
    torch.set_num_threads(1)
    keep_freed_memory()  # ST2's forward faulted its buffers in anew each call
    torch.manual_seed(torch_seed)
    loaded = load_policy(path, settings.scenario, key.profile, threads=threads)
    policy, meta = loaded.policy, loaded.meta
    masks = key.dropout or ("torch" if key.torch_seed is not None else None)
    if loaded.dropout_masks != masks:
        raise RuntimeError(f"{key.stem}: the key asks for dropout masks {masks!r}, the loaded "
                           f"policy draws {loaded.dropout_masks!r}")
    cfg = settings.config()
    generate_case(settings.scenario, case_seed(settings.phase, settings.first), cfg)
    # a stochastic policy's entry is one draw anyway: it computes only the environments still
    # running (run_episodes' skip_finished, 27-38 % fewer forwards for 100 cases on 64
    # environments); a deterministic one keeps the batches that made the committed entries
    skip = key.dropout == STOCHASTIC_MASKS
    start = time.perf_counter()
    records = run_episodes(policy, settings.scenario, settings.case_ids, phase=settings.phase,
                           num_envs=num_envs, config=cfg, orca_backend=settings.backend,
                           progress=progress, skip_finished=skip)
    seconds = time.perf_counter() - start
    trained = str(loaded.trained_on)
    info = {"policy": policy.name, "scenario": key.scenario, "phase": key.phase,
            "first_case": key.first, "cases": key.cases, "backend": key.backend,
            "humans_after_goal": key.humans_after_goal, "checkpoint": _relative(path),
            "checkpoint_sha256_16": key.checkpoint, "checkpoint_index_key": ikey,
            "method": meta["method"], "variant": meta["variant"], "profile": key.profile,
            "checkpoint_source": scrub(meta.get("source")), "torch_seed": torch_seed,
            "num_envs": num_envs, "dropout_masks": loaded.dropout_masks,
            "skip_finished": skip, "forward_threads": threads, "trained_on": trained,
            "rebuilt_for": loaded.rebuilt_for, "wall_time_s": seconds, "machine": machine(),
            "evaluated_at": datetime.now(UTC).isoformat(timespec="seconds"),
            "cache_key": asdict(key)}
    csv_path = directory / f"{key.stem}.csv"
    summary = write_results(records, csv_path, info, cfg)
    _register(directory, ikey, key.checkpoint, path, meta, entry=key)
    meta_out = json.loads(csv_path.with_suffix(".json").read_text())
    return Result(key, records, summary, csv_path, meta_out, "computed")


def _resolve(checkpoint) -> tuple[Path | None, str | None, str, dict]:
    """(file or None, index key or None, sha, meta) of a path, CheckpointRef or Known."""
    if isinstance(checkpoint, Known):
        return checkpoint.path, checkpoint.index_key, checkpoint.sha, checkpoint.meta
    if isinstance(checkpoint, CheckpointRef):
        ikey = index_key(checkpoint.method, checkpoint.variant, checkpoint.source,
                         checkpoint.seed)
        if checkpoint.path.is_file():
            return (checkpoint.path, ikey, *_hash_and_meta(checkpoint.path))
        info = read_index()["checkpoints"].get(ikey)
        if info is None:
            command = registry.produce_command(checkpoint.method, checkpoint.variant,
                                               checkpoint.source)
            raise NotAvailable(
                f"no {checkpoint.variant}-robot {checkpoint.method} checkpoint "
                f"({checkpoint.source}) at {checkpoint.path} and no cached result; produce it "
                f"with: {command}")
        return None, ikey, info["sha256_16"], dict(info["meta"])
    path = Path(checkpoint)
    if not path.is_file():
        raise NotAvailable(f"no checkpoint at {path}")
    return (path, None, *_hash_and_meta(path))


def lookup(checkpoint, settings: EvalSettings, *, profile: str | None = None,
           num_envs: int = NUM_ENVS, torch_seed: int = 0, compute: bool = True,
           progress: bool = False, threads: int | None = None) -> Result:
    """The evaluation of `checkpoint` (a path, registry.CheckpointRef or Known) under
    `settings` (EvalSettings: scenario, humans-after-goal rule, backend, case range) with
    `profile` (default: the checkpoint's), from the cache when an entry covers it, else
    computed now and cached (compute=True and the checkpoint file is here). Raises
    NotAvailable naming the command that produces a checkpoint, or ValueError for a
    checkpoint that cannot run the scenario. `threads` (None: every core this process may
    use) share out the compiled forward of a computation; the result is the same whatever
    the count."""
    if not isinstance(settings, EvalSettings):
        raise TypeError(f"lookup takes EvalSettings, got {settings!r}: e.g. "
                        f"EvalSettings.of('5H2O', cases=100), or evaluate_cached(checkpoint, "
                        f"'5H2O', cases=100)")
    path, ikey, sha, meta = _resolve(checkpoint)
    profile = profile or meta.get("profile", "paper")
    scenario = str(settings.scenario)
    extra = ({"torch_seed": int(torch_seed), "num_envs": int(num_envs),
              "dropout": STOCHASTIC_MASKS} if stochastic(meta["method"], profile) else {})
    key = CacheKey.of(sha, settings, profile, **extra)
    first, cases = settings.first, settings.cases
    directory = cache_dir()
    if path is not None:  # a hash from the file: it must be the scheme the cache is keyed by
        _require_current(read_dirs())
    found = None
    for masks in mask_fallbacks(key.dropout):
        # an entry made with torch's masks is an equally valid draw of the same stochastic
        # policy: served (under its own key, which says so) rather than recomputed
        found = _find_entry(read_dirs(), replace(key, dropout=masks))
        if found is not None:
            key = replace(key, dropout=masks)
            break
    if found is not None:
        entry, csv_path, entry_meta = found
        records = [r for r in read_records(csv_path.with_suffix(".csv"))
                   if first <= r.case < first + cases]
        summary = (entry_meta["summary"] if entry == key
                   else summarize(records, settings.config()))
        return Result(key, records, summary, csv_path.with_suffix(".csv"), entry_meta, "cache")
    method, variant, source = meta.get("method"), meta.get("variant"), None
    if ikey:
        method, variant, source = ikey.split("/")[:3]
    what = f"{method} ({variant}, {source or path}) on {scenario}"
    if path is None:
        hint = registry.produce_command(method, variant, source) if source else "herdrl train"
        raise NotAvailable(f"{what}: no cached result for these settings ({key.stem}) and the "
                           f"checkpoint file is not here; produce it with: {hint}")
    if not compute:
        raise NotComputed(f"{what}: not in the cache ({key.stem}) and compute=False")
    threads = available_cores() if threads is None else check_threads(threads)
    return _compute(path, key, settings, directory, ikey, progress, int(num_envs),
                    int(torch_seed), threads)


def evaluate_cached(checkpoint, scenario: str | Scenario, *, profile: str | None = None,
                    num_envs: int = NUM_ENVS, torch_seed: int = 0, compute: bool = True,
                    progress: bool = False, threads: int | None = None,
                    **settings) -> tuple[dict, Path]:
    """(summary, per-case CSV path) of `lookup` under EvalSettings.of(scenario, **settings)
    (humans_after_goal, backend, phase, first, cases by keyword); the keyword form for
    scripts and notebooks."""
    result = lookup(checkpoint, EvalSettings.of(scenario, **settings), profile=profile,
                    num_envs=num_envs, torch_seed=torch_seed, compute=compute,
                    progress=progress, threads=threads)
    return result.summary, result.path


def adopt_result(csv_path, checkpoint, *, cases: int, first: int = 0, phase: str = "test",
                 num_envs: int = NUM_ENVS, torch_seed: int = 0, note: str = "") -> Path:
    """Copy an evaluation made elsewhere (a write_results CSV + JSON, e.g. under
    data/results/authors_release/) into the cache as the entry of `checkpoint` (a file here)
    for the settings its JSON records. Only for results that the cache's own run would
    reproduce exactly: the same weights, profile, case range and (ST2) torch seed and number
    of environments; `note` says why. Returns the entry's CSV path."""
    csv_path, path = Path(csv_path), Path(checkpoint)
    source = json.loads(csv_path.with_suffix(".json").read_text())
    meta = _read_meta(path)
    records = read_records(csv_path)
    if [r.case for r in records] != list(range(first, first + cases)):
        raise ValueError(f"{csv_path} does not hold exactly cases {first}..{first + cases - 1}")
    if source.get("method", meta["method"]) != meta["method"]:
        raise ValueError(f"{csv_path} is a {source['method']} result, {path} a {meta['method']}")
    profile = source.get("profile") or meta["profile"]
    # the masks the source was made with (files written before dropout_masks existed: torch's)
    masks = source.get("dropout_masks", "torch")
    extra = ({"torch_seed": int(torch_seed), "num_envs": int(num_envs),
              "dropout": key_dropout(masks)}
             if stochastic(meta["method"], profile) else {})
    settings = EvalSettings.of(source["scenario"], humans_after_goal=source["humans_after_goal"],
                               backend=source["backend"], phase=phase, first=first, cases=cases)
    key = CacheKey.of(checkpoint_hash(path), settings, profile, **extra)
    directory = cache_dir()
    _require_current(read_dirs())
    ikey = next((k for k, v in read_index()["checkpoints"].items()
                 if v["sha256_16"] == key.checkpoint), None)
    target = directory / f"{key.stem}.csv"
    data = csv_path.read_bytes()
    atomic_write(target, lambda fh: fh.write(data))
    info = scrub(dict(source))
    info.update({"checkpoint": _relative(path), "checkpoint_sha256_16": key.checkpoint,
                 "checkpoint_index_key": ikey, "method": meta["method"],
                 "variant": meta["variant"], "profile": profile, "first_case": first,
                 "cases": cases, "phase": phase, "torch_seed": torch_seed,
                 "num_envs": num_envs, "trained_on": str(Scenario(meta["humans"],
                                                                  meta["other_robots"])),
                 "rebuilt_for": None, "adopted_from": _relative(csv_path),
                 "adoption_note": note, "cache_key": asdict(key), "results_csv": target.name})
    _write_json_atomic(target.with_suffix(".json"), info)
    _register(directory, ikey, key.checkpoint, path, meta, entry=key)
    return target


def cached_records(method: str, settings: EvalSettings, source: str, *, st2_cases: int = 100,
                   seed: int | None = None, compute: bool = False) -> list[EpisodeRecord] | None:
    """The per-case records of (method, source[, training seed]) under `settings` (the variant
    follows from its scenario: single robot where it has no other robots), or None where there
    is no such checkpoint or result and `compute` does not allow making one. ST2 runs
    `st2_cases` cases instead of settings.cases."""
    known = [k for k in known_checkpoints(method, settings.variant, source)
             if seed is None or k.seed == seed]
    if not known:
        return None
    if method == "st2":
        settings = settings.but(cases=st2_cases)
    try:
        return lookup(known[0], settings, compute=compute).records
    except (NotAvailable, ValueError):
        return None
