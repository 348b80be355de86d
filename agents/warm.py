"""Imported by the UAV process server before it forks any UAV: loads the shipped model
and runs one inference of each layer, so that torch's lazy one-time initialisation
(allocator pools, kernels' workspaces) happens once in the server and its pages are
shared copy-on-write by every UAV process instead of being allocated again in each."""

from __future__ import annotations


def _warm() -> None:
    try:
        import torch

        from .agent import DEFAULT_CHECKPOINT
        from .features import N_FEATURES, N_OWN
        from .tgat import HFGATModel

        torch.set_num_threads(1)
        if not DEFAULT_CHECKPOINT.is_file():
            return
        model, _ = HFGATModel.load(DEFAULT_CHECKPOINT)
        with torch.inference_mode():
            for n in (1, 4, 9, 16):
                feats = torch.zeros(1, n, model.local_cfg.window, N_FEATURES)
                own = torch.zeros(1, N_OWN)
                mask = torch.ones(1, n, dtype=torch.bool)
                model.local(feats, own, mask)
                model.regional(feats, own, mask)
                model.local.penultimate(feats, own, mask)
        # one compliance proof: the curve library's lazy state is made once, shared too
        from hfgat.identity import uav_key

        from compliance.entry import critical_event

        critical_event(uav_key(0, 0), 0, 0.0, "warm", 10.0, 1.0, 400.0, 15.0)
    except Exception:  # never stop the server from starting: warming is an optimisation
        pass


_warm()
