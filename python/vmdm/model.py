"""Trained models: ``load_model(path).sample(...)`` returns ``Motion`` objects."""
import numpy as np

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

    def sample(self, num=1, labels=None, sampler="ddim", steps=50, eta=0.0, guidance=1.0, seed=0, smooth=None,
               frames=0, ik_refine=0, progress=None, cancel=None, return_features=False, precision="fp32",
               foot_lock=True, first_row=0, root_follow=True, predicted_contacts=False):
        """Generates ``num`` motions.

        labels: {field: value}, e.g. {"content": "walk", "style": "tired"}; fields left out are
        unconditioned. sampler "ddpm" (1000 steps) or "ddim" (``steps``, ``eta``). ``guidance`` is
        the classifier-free guidance scale, ``smooth`` the Gaussian filter sigma in frames (0 off;
        None: the model's own, ``meta["smooth_sigma"]``), ``frames`` the length (0: the training window). ``progress(done, total)`` is called every
        step; ``cancel`` is a ``vmdm.CancelToken``. The GIL is released while the network runs.
        ``seed``: motion i of the batch draws the noise of the pair (seed, first_row + i), so
        ``sample(num=4, seed=s)[i]`` equals ``sample(num=1, seed=s, first_row=i)[0]``, and two seeds
        share no motion. ``precision`` "fp32" or "bf16" (the network's matrix
        products in bfloat16, about twice as fast on CPUs with AVX-512-BF16 or AMX). ``foot_lock``
        pins feet in contact with the floor (``vmdm.foot_lock``, leg IK), after moving the root so
        planted toes stay put (``root_follow``, ``vmdm.root_follow_feet``); False leaves them as
        decoded. The lock finds contacts from the toes' height and speed; with a model that has contact
        channels, ``predicted_contacts=True`` makes it follow the contacts the model predicted instead.
        ``return_features`` gives the network's features too (before foot locking).
        """
        r = self._core.sample(num, dict(labels or {}), sampler, steps, eta, guidance, seed, smooth, frames, ik_refine,
                              progress, cancel, precision, bool(foot_lock), int(first_row), bool(root_follow),
                              bool(predicted_contacts))
        motions = [Motion.from_dict(d) for d in r["motions"]]
        if r["contacts"] is not None:  # a model with contact channels: what it predicted, (F, 4) bool each
            for m, c in zip(motions, r["contacts"]):
                m.contacts = c
        return (motions, r["features"]) if return_features else motions

    # --- control: motions of any length, keyframes, paths, partial edits (vmdm/diffusion/control.h) ---

    def _controlled(self, num=1, labels=None, frames=0, overlap=16, schedule=None, key_frames=(), key_poses=None,
                    key_trans=None, path=None, keep_joints=(), source=None, sampler="ddim", steps=50, eta=0.0,
                    guidance=1.0, seed=0, smooth=None, precision="fp32", resample=1, foot_lock=True, progress=None,
                    cancel=None, first_row=0, root_follow=True):
        if schedule is not None and not isinstance(schedule, str):  # [(frame, {field: value}), ...]
            schedule = ",".join(f"{int(f)}:" + ";".join(f"{k}={v}" for k, v in dict(lab).items()) for f, lab in schedule)
        if isinstance(keep_joints, str):
            keep_joints = _core.joints_from_names(keep_joints)
        src_poses = src_trans = None
        src_fps = 0.0
        if source is not None:
            src_poses, src_trans, src_fps = source.poses, source.trans, float(source.fps)
        r = self._core.sample_controlled(num, dict(labels or {}), sampler, steps, eta, guidance, seed, smooth, precision,
                                         frames, overlap, schedule or "", list(key_frames), key_poses, key_trans, path,
                                         list(keep_joints), src_poses, src_trans, src_fps, resample, bool(foot_lock),
                                         progress, cancel, int(first_row), bool(root_follow))
        return [Motion.from_dict(d) for d in r["motions"]]

    def generate_long(self, frames, schedule=None, labels=None, overlap=16, **kw):
        """A motion of ``frames`` frames (any length) made in overlapping windows, each continuing from
        the last ``overlap`` frames of the one before. ``schedule`` changes labels along the way:
        ``[(0, {"content": "walk"}), (120, {"content": "run"})]`` or "0:content=walk,120:content=run".
        Other keywords as ``sample`` (num, steps, guidance, seed, smooth, precision, progress, cancel);
        ``foot_lock=False`` leaves sliding feet as sampled (long motions and paths pin them by default;
        see ``vmdm.foot_lock``)."""
        return self._controlled(frames=frames, schedule=schedule, labels=labels, overlap=overlap, **kw)

    def inbetween(self, key_poses, key_trans, key_frames, frames=0, labels=None, **kw):
        """A motion that passes through keyed poses: ``key_poses`` (K, J, 3) axis-angle and
        ``key_trans`` (K, 3) pelvis positions (world, Y up) at output frames ``key_frames`` (K,
        increasing). ``frames`` 0: up to the last key."""
        return self._controlled(key_poses=key_poses, key_trans=key_trans, key_frames=key_frames, frames=frames,
                                labels=labels, **kw)

    def follow_path(self, path, frames=0, labels=None, **kw):
        """A motion whose pelvis follows ``path`` (F, 2): floor positions (x, z) per frame, NaN rows free."""
        return self._controlled(path=path, frames=frames, labels=labels, **kw)

    def edit(self, source, keep_joints, labels=None, **kw):
        """Keeps ``keep_joints`` (indices, or names / groups such as "legs", "upper_body") of ``source``
        (a ``vmdm.Motion`` at the model's fps) at every frame and regenerates the rest with ``labels``.
        Keeping the pelvis (as "legs" does) keeps the root trajectory too."""
        return self._controlled(source=source, keep_joints=keep_joints, labels=labels,
                                frames=kw.pop("frames", source.num_frames), **kw)

    def generate_loop(self, frames=0, labels=None, travelling=True, gap=None, num=1, seed=0, first_row=0, resample=1,
                      **kw):
        """``num`` cyclic motions of ``frames`` frames (0: the model's window): played over and
        over, each last frame flows into its first (vmdm/loop.py): a sample made periodic in its
        root, rolled by about half its length and inpainted over ``gap`` frames (default a third of the
        length) around the old wrap, every other frame kept as a key.  ``travelling`` True: the
        root travels uniformly, ``motion.travel`` (3,) metres per cycle (Y up; cycle k plays
        moved by k * travel); False: the loop stays on its spot (travel 0), for in-place labels.
        The facing is the same at both ends.  Other keywords as ``sample`` (steps, guidance,
        sampler, smooth, precision, foot_lock, progress, cancel); loop i draws the noise of
        (seed, first_row + i) for its sample and for its inpainting."""
        from . import loop

        F = int(frames) or int(self.meta["window"])
        if F < 8:
            raise ValueError(f"a loop needs at least 8 frames, got {F}")
        gap = int(gap) if gap else max(6, F // 3)
        if not 2 <= gap <= F - 4:
            raise ValueError(f"the loop's gap must be 2 to {F - 4} frames, got {gap}")
        if F > self.meta["window"]:
            base = self.generate_long(F, labels=labels, num=num, seed=seed, first_row=first_row, **kw)
        else:
            base = self.sample(num=num, labels=labels, frames=F, seed=seed, first_row=first_row, **kw)
        out = []
        for i, m in enumerate(base):
            h, regenerated = loop.plan(m.positions, gap)
            keys = np.setdiff1d(np.arange(F), regenerated)
            poses, trans, travel = loop.prepare(m, travelling, h)
            g = self.inbetween(poses[keys], trans[keys], keys.tolist(), frames=F, labels=labels, num=1, seed=seed,
                               first_row=first_row + i, resample=resample, **kw)[0]
            poses, trans = loop.join_gap(g.poses, g.trans, regenerated[0], regenerated[-1])
            poses, trans, travel3 = loop.finish(poses, trans, travel)
            lm = Motion(poses=poses, trans=trans, fps=m.fps, labels=dict(m.labels or labels or {}), source="vmdm loop")
            lm.loop, lm.travel, lm.regenerated = True, travel3, regenerated
            out.append(lm)
        return out

    def __repr__(self):
        return f"<vmdm.Model {self.representation}/{self.meta['objective']} labels={list(self.labels)} from {self.path}>"


def load_model(path):
    """Loads a checkpoint written by ``vmdm train`` (raises vmdm.CheckpointError, a ValueError)."""
    return Model(path)
