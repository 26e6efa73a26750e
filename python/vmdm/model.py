"""Trained models: ``load_model(path).sample(...)`` returns ``Motion`` objects."""
from . import _core
from .motion import Motion


class Model:
    """A checkpoint loaded for sampling. ``labels`` maps each label field to its valid values."""

    def __init__(self, path):
        self.path = str(path)
        self._core = _core.CoreModel.load(self.path)
        self.meta = self._core.meta

    @property
    def labels(self):
        return self.meta["labels"]

    @property
    def representation(self):
        return self.meta["representation"]

    def sample(self, num=1, labels=None, sampler="ddim", steps=50, eta=0.0, guidance=1.0, seed=0, smooth=1.0,
               frames=0, ik_refine=0, progress=None, cancel=None, return_features=False, precision="fp32"):
        """Generates ``num`` motions.

        labels: {field: value}, e.g. {"content": "walk", "style": "tired"}; fields left out are
        unconditioned. sampler "ddpm" (1000 steps) or "ddim" (``steps``, ``eta``). ``guidance`` is
        the classifier-free guidance scale, ``smooth`` the Gaussian filter sigma in frames (0 off),
        ``frames`` the length (0: the training window). ``progress(done, total)`` is called every
        step; ``cancel`` is a ``vmdm.CancelToken``. The GIL is released while the network runs.
        ``seed``: motion i of the batch uses seed + i, so ``sample(num=4, seed=s)[i]`` equals
        ``sample(num=1, seed=s + i)[0]``. ``precision`` "fp32" or "bf16" (the network's matrix
        products in bfloat16, about twice as fast on CPUs with AVX-512-BF16 or AMX).
        """
        r = self._core.sample(num, dict(labels or {}), sampler, steps, eta, guidance, seed, smooth, frames, ik_refine,
                              progress, cancel, precision)
        motions = [Motion.from_dict(d) for d in r["motions"]]
        return (motions, r["features"]) if return_features else motions

    def __repr__(self):
        return f"<vmdm.Model {self.representation}/{self.meta['objective']} labels={list(self.labels)} from {self.path}>"


def load_model(path):
    """Loads a checkpoint written by ``vmdm train`` (raises vmdm.CheckpointError, a ValueError)."""
    return Model(path)
