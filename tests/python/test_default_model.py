"""models/default.pt, the model the add-on and `make demo` use: it is what its model card says, it is
small enough to ship, and what it generates for a label moves like that label on a human body."""
import re
import subprocess

import numpy as np
import pytest

import vmdm
from conftest import ROOT, VMDM

MODEL = ROOT / "models" / "default.pt"
CARD = (ROOT / "models" / "README.md").read_text()


def card_field(name):
    m = re.search(rf"^\| {re.escape(name)} \| (.+) \|$", CARD, re.M)
    assert m, f"models/README.md has no '{name}' row"
    return m.group(1)


def test_default_model_is_what_its_card_says():
    assert MODEL.stat().st_size <= 25 * 2**20
    meta = vmdm.load_model(MODEL).meta
    rep, obj = re.match(r"`(\w+)`.*? / `(\w+)`", card_field("representation / objective")).groups()
    assert (meta["representation"], meta["objective"]) == (rep, obj)
    assert f"{meta['step']:,} steps" in card_field("training")
    conditioning = card_field("conditioning")
    for field in ("content", "style"):  # conditioned on both, with the vocabulary sizes the card gives
        assert f"{field} ({len(meta['labels'][field])} values)" in conditioning
    params = int(re.search(r"([\d,]+) parameters", card_field("architecture")).group(1).replace(",", ""))
    # weights in float32 and small extras; optimizer state (exported away) would triple the file
    assert 4 * params < MODEL.stat().st_size < 1.3 * 4 * params


@pytest.fixture(scope="module")
def samples():
    model = vmdm.load_model(MODEL)
    return {c: model.sample(num=4, labels={"content": c}, steps=20, seed=0) for c in ("walk", "run", "bow")}


def test_default_model_motions_stand_on_the_floor_with_human_proportions(samples):
    for content, motions in samples.items():
        for m in motions:
            p = m.positions
            assert p.shape == (64, 24, 3) and np.isfinite(p).all()
            height = p[:, 15, 1] - p[:, [10, 11], 1].min(1)  # head above the lower foot
            # stature: the upright frames (a bow spends most of its window bent, head lowered)
            assert 1.2 < np.percentile(height, 90) < 1.9, (content, np.percentile(height, 90))
            feet = p[:, [7, 8, 10, 11], 1].min(1)  # the lowest foot joint, near the floor (y = 0)
            assert np.abs(np.median(feet)) < 0.12, (content, np.median(feet))


def test_default_model_follows_the_content_label(samples):
    """Walks and runs travel; a bow stays in place; runs travel faster than walks."""
    def speed(m):  # horizontal pelvis travel, metres per second
        return np.linalg.norm(m.positions[-1, 0, [0, 2]] - m.positions[0, 0, [0, 2]]) / (m.num_frames / m.fps)

    v = {c: float(np.median([speed(m) for m in ms])) for c, ms in samples.items()}
    print("median pelvis speed (m/s):", v)
    assert v["walk"] > 0.5 and v["run"] > v["walk"] and v["bow"] < 0.4 * v["walk"]


def test_batched_sampling_gives_each_motion_its_own_noise_stream():
    """sample(num=3, seed=s)[i] is sample(num=1, seed=s, first_row=i): the add-on generates its
    variations in one batched call and any one of them can be made again alone. Two seeds share
    no motion (row i of seed s used to be row i - 1 of seed s + 1)."""
    model = vmdm.load_model(MODEL)
    kw = dict(labels={"content": "walk"}, steps=20, foot_lock=False)
    batch = model.sample(num=3, seed=7, **kw)
    for i, m in enumerate(batch):
        alone = model.sample(num=1, seed=7, first_row=i, **kw)[0]
        assert np.abs(alone.positions - m.positions).max() < 1e-3  # metres: float rounding only
    assert np.abs(batch[0].positions - batch[1].positions).max() > 0.05  # and they do differ
    other = model.sample(num=3, seed=8, **kw)
    gaps = [np.abs(a.positions - b.positions).max() for a in batch for b in other]
    assert min(gaps) > 0.05, gaps


def test_two_seeds_share_no_noise_row():
    """The initial noise of every row (a 1-step DDIM returns x0 from it; the features show it) is
    distinct across seeds 0..3 x rows 0..63, and row i alone equals row i in the batch."""
    model = vmdm.load_model(MODEL)
    kw = dict(steps=1, smooth=0, foot_lock=False, return_features=True)
    rows = {}
    for seed in range(4):
        _, f = model.sample(num=64, seed=seed, **kw)
        for i in range(64):
            rows[(seed, i)] = f[i].ravel()
    keys = list(rows)
    X = np.stack([rows[k] for k in keys])
    d = np.abs(X[:, None, :] - X[None, :, :]).max(-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 1e-3, "two (seed, row) pairs gave the same motion"
    _, alone = model.sample(num=1, seed=2, first_row=41, **kw)
    assert np.abs(alone[0].ravel() - rows[(2, 41)]).max() < 1e-4


def test_large_batches_run_in_chunks_that_do_not_change_the_motions():
    """A large batch goes through the network 128 guided motions at a time and is decoded and
    foot-locked 64 at a time (peak memory at batch 1000: 3.6 -> 1.0 GB). The motions on either side
    of each seam are the ones sampled alone."""
    model = vmdm.load_model(MODEL)
    kw = dict(labels={"content": "walk"}, guidance=2.0, steps=3)
    batch = model.sample(num=260, seed=11, **kw)
    assert len(batch) == 260
    for i in (63, 64, 127, 128, 255, 256, 259):
        alone = model.sample(num=1, seed=11, first_row=i, **kw)[0]
        assert np.abs(alone.positions - batch[i].positions).max() < 1e-3, i  # metres: float rounding only
        assert np.abs(alone.poses - batch[i].poses).max() < 1e-3, i


@pytest.mark.skipif(not vmdm.has_fast_bf16(), reason="no native bf16 on this CPU")
def test_bf16_sampling_stays_close_to_fp32():
    """precision='bf16' rounds the network's product operands to bfloat16. From the same noise,
    DDIM's deterministic path then lands on nearly the same motion."""
    model = vmdm.load_model(MODEL)
    labels = {"content": "run"}
    fp32 = model.sample(num=4, labels=labels, steps=50, seed=3)
    bf16 = model.sample(num=4, labels=labels, steps=50, seed=3, precision="bf16")
    err = np.array([np.linalg.norm(a.positions - b.positions, axis=-1).mean() for a, b in zip(fp32, bf16)])
    spread = np.linalg.norm(fp32[0].positions - fp32[1].positions, axis=-1).mean()  # two different motions
    print("mean joint distance bf16 vs fp32 (m):", err.round(4), "between two fp32 motions:", round(float(spread), 3))
    assert err.max() < 0.05 and err.max() < 0.25 * spread
    assert err.max() > 0  # bf16 really ran
    with pytest.raises(ValueError, match="fp32 or bf16"):
        model.sample(precision="fp16")


def test_sampling_uses_the_filter_sigma_stored_in_the_model(tmp_path):
    """The default model carries the sigma its evaluation chose (1.25, models/README.md);
    sample(), `vmdm sample` and `vmdm export --smooth` agree on it, and an explicit sigma wins."""
    model = vmdm.load_model(MODEL)
    assert model.meta["smooth_sigma"] == 1.25
    kw = dict(num=2, labels={"content": "walk"}, steps=5, seed=1, foot_lock=False)
    default, explicit, one = model.sample(**kw), model.sample(smooth=1.25, **kw), model.sample(smooth=1.0, **kw)
    np.testing.assert_array_equal(default[0].poses, explicit[0].poses)
    assert np.abs(default[0].poses - one[0].poses).max() > 1e-4
    out = tmp_path / "m.pt"
    subprocess.run([str(VMDM), "export", "--model", str(MODEL), "--out", str(out), "--smooth", "0"], check=True,
                   capture_output=True)
    zero = vmdm.load_model(out)
    assert zero.meta["smooth_sigma"] == 0.0
    np.testing.assert_array_equal(zero.sample(**kw)[0].poses, model.sample(smooth=0.0, **kw)[0].poses)
