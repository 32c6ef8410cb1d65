"""The weights digest the legacy-resume fixture records: one definition for the script that
writes the fixture (run with the old code) and for tests/test_train.py (the new code)."""
import hashlib

import torch


def weights_digest(state_dict: dict) -> str:
    """sha256 over the tensors' names, dtypes, shapes and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(state_dict):
        tensor = state_dict[name].detach().cpu().contiguous()
        digest.update(f"{name}\0{tensor.dtype}\0{list(tensor.shape)}\0".encode())
        digest.update(tensor.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()
