"""Load the authors' released state dicts (`best_val.pth`, reference §9.9) into our models.

Most networks keep the authors' parameter names. Two differ:
- HeR-DRL / HoR-DRL stack the per-edge-type GraphConv weights: the authors'
  `conv.conv1.<edge type>.lin_rel.weight` (GNN.conv1... in single HeR) become slices of our
  `conv1.rel_weight[e]` (lin_rel.bias -> rel_bias, lin_root.weight -> root_weight), with e the
  edge type's position in `model.edge_types` (HoR: one edge type).
- ST2's modules are renamed (see `_st2_name`).
Loading is strict: every authors tensor is used once, every parameter of ours is filled, and
shapes must agree; anything else is a ValueError that says what did not fit.
"""
from __future__ import annotations

import logging
import re
from collections.abc import Mapping
from pathlib import Path

import torch
from torch import nn

from herdrl.models import METHODS, VARIANTS, build_model, check_names
from herdrl.policies.checkpoints import save_checkpoint
from herdrl.util.paths import portable_path

log = logging.getLogger(__name__)

AUTHORS_HUMANS = 5
AUTHORS_OTHER_ROBOTS = {"single": 0, "multi": 2}
_COMMON = {"GAT_DRL": "gat-drl", "HeR_DRL": "her-drl", "HoR_DRL": "hor-drl",
           "LSTM_RL": "lstm-rl", "SARL": "lm-sarl", "st2_3frame": "st2"}
# (variant, the authors' folder under crowd_nav/data/<variant>/) -> our method name
AUTHORS_MODELS: dict[tuple[str, str], str] = {
    **{("single", folder): method for folder, method in _COMMON.items()},
    **{("multi", folder): method for folder, method in _COMMON.items()},
    ("multi", "HeR_DRL_nocate"): "her-drl-nocate",
    ("multi", "HoR_DRL_nocate"): "hor-drl-nocate",
}
AUTHORS_OPTIONS = {"st2": {"authors_attention": True}}


def read_authors_state_dict(path) -> dict[str, torch.Tensor]:
    """The flat float32 state dict of an authors' .pth file, on the CPU."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no authors' state dict at {path}")
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ValueError(f"{path}: not a plain tensor state dict (the authors' HeR "
                         "in_model.pth files hold lazy, uninitialised GraphConv weights: use "
                         f"best_val.pth). torch.load said: {first}") from err
    if not isinstance(sd, Mapping) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise ValueError(f"{path}: expected a flat state dict (name -> tensor), got "
                         f"{type(sd).__name__}" + (" (a herdrl checkpoint? use "
                         "herdrl.policies.checkpoints.load_checkpoint)" if isinstance(sd, Mapping)
                                                     and "format" in sd else ""))
    lazy = [k for k, v in sd.items() if nn.parameter.is_lazy(v)]
    if lazy:
        raise ValueError(f"{path}: uninitialised (lazy) parameters {lazy[:3]}...; "
                         "use best_val.pth")
    return dict(sd)


_ST2_BLOCK = {"Spatial_encoder": "spatial", "temporal_encoder": "temporal"}
_ST2_HEAD = {"value_Linear_1": "head.0", "value_Linear_2": "head.2", "value_Linear_3": "head.4"}


def _st2_name(ours: str) -> str:
    """Our ST2 key -> the authors' key."""
    m = re.fullmatch(r"(spatial|temporal)\.(final_norm|.+)\.(weight|bias)", ours)
    if m:
        block = {v: k for k, v in _ST2_BLOCK.items()}[m.group(1)]
        inner = "encoder_norm" if m.group(2) == "final_norm" else f"layers.0.{m.group(2)}"
        return f"{block}.{inner}.{m.group(3)}"
    if ours.startswith("embedding."):
        return "Embedding." + ours
    for theirs, mine in _ST2_HEAD.items():
        if ours.startswith(mine + "."):
            return theirs + ours[len(mine):]
    return ours


def _sources(model: nn.Module) -> dict[str, list[str]]:
    """For each of our state-dict keys, the authors' key(s) it comes from (several = stacked
    along a new leading axis, one per edge type)."""
    from herdrl.models.her_drl import HeRDRL
    from herdrl.models.hor_drl import HoRDRL
    from herdrl.models.st2 import ST2

    conv_part = {"rel_weight": "lin_rel.weight", "rel_bias": "lin_rel.bias",
                 "root_weight": "lin_root.weight"}
    out: dict[str, list[str]] = {}
    for key in model.state_dict():
        layer, _, part = key.partition(".")
        if isinstance(model, HeRDRL) and layer in ("conv1", "conv2"):
            prefix = "GNN" if model.variant == "single" else "conv"
            out[key] = [f"{prefix}.{layer}.{e.name}.{conv_part[part]}" for e in model.edge_types]
        elif isinstance(model, HoRDRL) and layer in ("conv1", "conv2"):
            out[key] = [f"conv.{layer}.{conv_part[part]}"]
        elif isinstance(model, ST2):
            out[key] = [_st2_name(key)]
        else:
            out[key] = [key]
    return out


def _problems(sd: Mapping[str, torch.Tensor], model: nn.Module) -> tuple[dict, list[str]]:
    """(our state dict built from `sd`, list of what did not fit)."""
    sources, ours = _sources(model), model.state_dict()
    mapped, problems = {}, []
    missing = [k for keys in sources.values() for k in keys if k not in sd]
    used = {k for keys in sources.values() for k in keys}
    unused = sorted(set(sd) - used)
    if missing:
        problems.append(f"missing keys {missing[:6]}{' ...' if len(missing) > 6 else ''}")
    if unused:
        problems.append(f"unused keys {unused[:6]}{' ...' if len(unused) > 6 else ''}")
    for key, keys in sources.items():
        if any(k not in sd for k in keys):
            continue
        parts = [sd[k] for k in keys]
        if len({tuple(p.shape) for p in parts}) != 1:
            problems.append(f"{keys}: differing shapes {[tuple(p.shape) for p in parts]}")
            continue
        value = torch.stack(parts) if ours[key].dim() == parts[0].dim() + 1 else parts[0]
        if value.shape != ours[key].shape:
            problems.append(f"{keys[0]}: shape {tuple(parts[0].shape)} does not fit "
                            f"{key} {tuple(ours[key].shape)}")
            continue
        mapped[key] = value.to(ours[key].dtype)
    return mapped, problems


def _lookalikes(sd: Mapping[str, torch.Tensor]) -> list[str]:
    """'variant/method' of every authors' configuration `sd` fits exactly."""
    fits = []
    for (variant, _), method in AUTHORS_MODELS.items():
        model = build_model(method, variant, AUTHORS_HUMANS, AUTHORS_OTHER_ROBOTS[variant],
                            **AUTHORS_OPTIONS.get(method, {}))
        if not _problems(sd, model)[1]:
            fits.append(f"{variant}/{method}")
    return fits


def load_authors_model(state_dict_path, method: str, variant: str, humans: int | None = None,
                       other_robots: int | None = None) -> nn.Module:
    """Our `method` model (`variant`) holding the authors' released weights.

    state_dict_path: an authors' best_val.pth (or an already loaded state dict). humans /
    other_robots default to the authors' 5 / 2 (multi) or 0 (single). ST2 is built with the
    authors' attention (authors_attention=True). Raises ValueError if the dict does not fit.
    """
    check_names(method, variant)
    humans = AUTHORS_HUMANS if humans is None else humans
    other_robots = AUTHORS_OTHER_ROBOTS[variant] if other_robots is None else other_robots
    if isinstance(state_dict_path, Mapping):
        sd, where = dict(state_dict_path), "state dict"
    else:
        sd, where = read_authors_state_dict(state_dict_path), str(state_dict_path)
    model = build_model(method, variant, humans, other_robots, **AUTHORS_OPTIONS.get(method, {}))
    mapped, problems = _problems(sd, model)
    if problems:
        fits = _lookalikes(sd)
        hint = f"; it fits the authors' {', '.join(fits)}" if fits else ""
        raise ValueError(f"{where} is not the authors' {variant} {method} "
                         f"(humans={humans}, other_robots={other_robots}): "
                         + "; ".join(problems) + hint)
    model.load_state_dict(mapped, strict=True)
    return model


def _data_root(src: Path) -> Path:
    """The folder holding {single,multi}/<Folder>/best_val.pth inside `src`."""
    if (src / "crowd_nav" / "data").is_dir():
        return src / "crowd_nav" / "data"  # a clone of the authors' repository
    if any((src / v).is_dir() for v in VARIANTS):
        return src  # laid out like shared/authors_release
    raise ValueError(f"{src}: expected {{single,multi}}/<model>/best_val.pth or a clone of the "
                     "authors' repository (crowd_nav/data/{single,multi}/...)")


def import_authors(src, out_dir) -> list[Path]:
    """Convert every authors' best_val.pth found under `src` to a herdrl checkpoint.

    Writes out_dir/<single|multi>/<Folder>.pt (meta: method, variant, humans, other_robots,
    profile="authors", source, authors_folder; st2 also authors_attention=True) and returns
    the written paths. `source` names the .pth file from `src`'s own name on
    (authors_release/multi/HeR_DRL/best_val.pth), or relative to the project inside it. Models absent from `src` (the repository's HEAD deleted the HeR folders)
    are skipped with a warning; finding none is an error.
    """
    src, out_dir = Path(src), Path(out_dir)
    root = _data_root(src)
    written = []
    for (variant, folder), method in AUTHORS_MODELS.items():
        path = root / variant / folder / "best_val.pth"
        if not path.is_file():
            log.warning("no %s; skipping %s %s", path, variant, method)
            continue
        model = load_authors_model(path, method, variant)
        meta = {"method": method, "variant": variant, "humans": AUTHORS_HUMANS,
                "other_robots": AUTHORS_OTHER_ROBOTS[variant], "profile": "authors",
                "source": portable_path(path, base=src), "authors_folder": folder,
                **AUTHORS_OPTIONS.get(method, {})}
        written.append(save_checkpoint(out_dir / variant / f"{folder}.pt", model, meta))
    if not written:
        raise FileNotFoundError(f"no authors' best_val.pth found under {root}")
    return written


__all__ = ["AUTHORS_MODELS", "AUTHORS_HUMANS", "AUTHORS_OTHER_ROBOTS", "METHODS",
           "import_authors", "load_authors_model", "read_authors_state_dict"]
