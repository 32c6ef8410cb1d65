"""herdrl checkpoints: a model's state dict plus the metadata that rebuilds it.

File = torch.save({"format": "herdrl-checkpoint", "version": 1, "meta": meta,
"state_dict": ...}), readable with torch.load(weights_only=True). meta holds at least
method, variant, humans, other_robots, profile (observation profile: "paper" | "authors") and
source (where the weights came from), plus the method's constructor options (e.g. st2's
authors_attention). Values must be plain data (str, int, float, bool, None, lists, dicts).
`source` is recorded relative to the project (herdrl.util.paths), never as a machine's path.

`content_hash` identifies a checkpoint by what it computes: its tensors (names, dtypes, shapes,
bytes) and its meta less `source`, so the same weights imported from another folder, or saved
by another torch version, keep their hash (the results cache is keyed by it).
"""
from __future__ import annotations

import hashlib
import json
import pickle
import re
import warnings
from pathlib import Path

import torch
from torch import nn

from herdrl.models import OPTIONS, build_model
from herdrl.util.atomic import atomic_write

FORMAT = "herdrl-checkpoint"
VERSION = 1
REQUIRED_META = ("method", "variant", "humans", "other_robots", "profile", "source")
HASH_SCHEME = "herdrl-content-v1"  # what content_hash digests (see there)
UNHASHED_META = ("source",)  # where the weights came from, not what they are


def _complete_meta(model: nn.Module, meta: dict) -> dict:
    """meta with the model's own build config filled in; a conflict is an error."""
    meta = dict(meta)
    for key, value in getattr(model, "herdrl_config", {}).items():
        if key in meta and meta[key] != value:
            raise ValueError(f"meta[{key!r}] = {meta[key]!r} but the model was built with "
                             f"{key} = {value!r}")
        meta.setdefault(key, value)
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"checkpoint meta lacks {missing} (required: {list(REQUIRED_META)})")
    try:
        json.dumps(meta)
    except TypeError as err:
        raise ValueError(f"checkpoint meta must be plain data (str/int/float/bool/list/dict): "
                         f"{err}") from None
    return meta


def save_checkpoint(path, model: nn.Module, meta: dict) -> Path:
    """Write `model`'s weights and `meta` to `path` atomically (temp file, then os.replace)."""
    path = Path(path)
    meta = _complete_meta(model, meta)
    payload = {"format": FORMAT, "version": VERSION, "meta": meta,
               "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}}
    atomic_write(path, lambda fh: torch.save(payload, fh))
    return path


ZIP_MAGIC = b"PK\x03\x04"  # torch.save's format since torch 1.6
PICKLE_MAGIC = b"\x80"  # the legacy format starts with a pickle protocol opcode


# Where the classes pickled in a training state (last.pt) written before herdrl's subpackages
# (December 2026) live now: such a file still resumes.
MOVED_MODULES = {
    "herdrl.config": "herdrl.sim.config", "herdrl.actions": "herdrl.sim.actions",
    "herdrl.scenarios": "herdrl.sim.scenarios", "herdrl.orca": "herdrl.sim.orca",
    "herdrl.reward": "herdrl.sim.reward", "herdrl.env": "herdrl.sim.env",
    "herdrl.metrics": "herdrl.sim.metrics", "herdrl.graphs": "herdrl.models.graphs",
    "herdrl.observation": "herdrl.policies.observation",
    "herdrl.agent": "herdrl.policies.value_policy", "herdrl.train": "herdrl.learn.train",
    "herdrl.updates": "herdrl.learn.updates",
}


class _MovedUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        return super().find_class(MOVED_MODULES.get(module, module), name)


class _MovedPickle:
    """A pickle module for torch.load that finds classes under their current module names."""
    Unpickler = _MovedUnpickler
    load = staticmethod(lambda fh, **kw: _MovedUnpickler(fh, **kw).load())


def load_torch_file(path, *, weights_only: bool = True, what: str = "herdrl checkpoint"):
    """torch.load(path) on the CPU with every failure as one ValueError naming the file and the
    reason (no traceback, none of torch's advice, no warnings). With weights_only=False (our
    own training state, last.pt) only torch's zip format is accepted, so bytes that are not a
    torch file are never unpickled."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except FileNotFoundError:
        raise FileNotFoundError(f"no checkpoint at {path}") from None
    except IsADirectoryError:
        raise ValueError(f"{path} is a directory, not a {what} file") from None
    except OSError as err:
        raise ValueError(f"cannot read {path}: {err.strerror or err}") from None
    if not head:
        raise ValueError(f"{path} is not a {what} (empty file)")
    if not (head == ZIP_MAGIC or (weights_only and head.startswith(PICKLE_MAGIC))):
        raise ValueError(f"{path} is not a {what} (not a torch file: "
                         + ("neither a zip archive nor a pickle)" if weights_only else
                            "not a zip archive)"))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if weights_only:
                return torch.load(path, map_location="cpu", weights_only=True)
            return torch.load(path, map_location="cpu", weights_only=False,
                              pickle_module=_MovedPickle)
    except Exception as err:  # noqa: BLE001 - torch raises many types; all mean "unreadable"
        raise ValueError(f"{path} is not a readable {what} ({_load_failure(err, head)})") \
            from None


def _load_failure(err: Exception, head: bytes) -> str:
    """A one-line reason for a failed torch.load, without torch's advice text."""
    text = str(err)
    if "Weights only load failed" in text:
        found = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
        if found:
            return ("it holds pickled Python objects that a weights-only load refuses, e.g. "
                    + found.group(1))
        found = re.search(r"WeightsUnpickler error:\s*(.*?)\s*(Check the documentation|$)",
                          text, re.DOTALL)
        why = " ".join(found.group(1).split())[:120] if found else ""
        return "corrupt or not a torch file" + (f": {why}" if why else "")
    if head == ZIP_MAGIC and ("PytorchStreamReader" in text or "zip" in text.lower()):
        return "truncated or corrupt: its zip archive cannot be read"
    if isinstance(err, EOFError):
        return "truncated: the data ends early"
    first = text.strip().splitlines()[0] if text.strip() else ""
    first = first.split(". ")[0][:120]
    return type(err).__name__ + (f": {first}" if first else "")


def content_hash(payload: dict) -> str:
    """First 16 hex digits of the sha256 of a checkpoint payload's content (read_checkpoint's
    dict): HASH_SCHEME, the meta less UNHASHED_META as sorted JSON, then per tensor in name
    order its name, dtype, shape and raw bytes (little-endian, C order). Independent of the
    file's bytes (torch's zip layout) and of where it was imported from."""
    digest = hashlib.sha256(HASH_SCHEME.encode() + b"\0")
    meta = {k: v for k, v in payload["meta"].items() if k not in UNHASHED_META}
    digest.update(json.dumps(meta, sort_keys=True, separators=(",", ":")).encode() + b"\0")
    for name in sorted(payload["state_dict"]):
        tensor = payload["state_dict"][name].detach().cpu().contiguous()
        digest.update(f"{name}\0{tensor.dtype}\0{list(tensor.shape)}\0".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()[:16]


def read_checkpoint(path) -> dict:
    """The raw payload {format, version, meta, state_dict} of a herdrl checkpoint. Anything
    else (a missing, empty, truncated or foreign file) is one ValueError / FileNotFoundError
    naming the file and the reason."""
    path = Path(path)
    payload = load_torch_file(path)
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ValueError(f"{path} is not a herdrl checkpoint (for the authors' released "
                         "state dicts use herdrl.policies.authors.load_authors_model / import_authors)")
    if payload.get("version") != VERSION:
        raise ValueError(f"{path}: unsupported checkpoint version {payload.get('version')!r}")
    meta = payload.get("meta")
    missing = [k for k in REQUIRED_META if k not in meta] if isinstance(meta, dict) else ["meta"]
    if not isinstance(payload.get("state_dict"), dict):
        missing.append("state_dict")
    if missing:
        raise ValueError(f"{path} is not a complete herdrl checkpoint (it lacks {missing})")
    return payload


def load_checkpoint(path) -> tuple[nn.Module, dict]:
    """(model, meta): the model rebuilt from meta with build_model, weights loaded strictly."""
    payload = read_checkpoint(path)
    meta = payload["meta"]
    try:
        options = {k: meta[k] for k in OPTIONS.get(meta["method"], ()) if k in meta}
        model = build_model(meta["method"], meta["variant"], meta["humans"],
                            meta["other_robots"], **options)
        model.load_state_dict(payload["state_dict"], strict=True)
    except (TypeError, KeyError, RuntimeError, ValueError) as err:
        first = (str(err).strip().splitlines() or [""])[0][:160]
        raise ValueError(f"{path}: its weights do not rebuild a {meta['method']} "
                         f"{meta['variant']}-robot model ({type(err).__name__}: {first})") \
            from None
    return model, meta
