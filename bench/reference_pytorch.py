#!/usr/bin/python3
"""The reference that `vmdm bench sample|train` compares against: vMDM's denoiser written the way
the official MDM code writes it, in plain PyTorch (Debian's python3-torch 1.13): a seq-first
``nn.TransformerEncoder`` (GELU, post-norm), eval and ``no_grad`` for sampling, the same cosine
schedule, v objective and DDIM / DDPM loops; for training, one Adam step on the x0 MSE alone.

Random weights (speed does not depend on them). PyTorch runs with its own defaults (OpenBLAS for fp32
products, its own thread count); `vmdm bench` starts it with OMP_WAIT_POLICY=PASSIVE, its best
setting here for fp32. ``--autocast bf16`` runs the network under ``torch.autocast("cpu",
dtype=torch.bfloat16)``, as a PyTorch user would for speed (`vmdm bench` then tries 1 and all
threads, passive and active waiting, and keeps the fastest). Prints one JSON object.

    /usr/bin/python3 bench/reference_pytorch.py sample --preset paper --batch 64 --sampler ddim --total-steps 50
    /usr/bin/python3 bench/reference_pytorch.py train --preset cpu --batch 64 --steps 3
"""
import argparse
import json
import math
import sys
import time

try:
    import torch
    from torch import nn
except ImportError:  # the caller reports this
    print(json.dumps({"error": "python3-torch is not installed (apt-get install python3-torch)"}))
    sys.exit(2)

PRESETS = {"paper": (512, 8, 1024, 4), "cpu": (256, 4, 512, 4), "tiny": (64, 2, 128, 2)}
FRAMES, FEATURES, LABEL_SIZES, T = 64, 150, (10, 7), 1000


def sinusoidal(n, d):
    pos = torch.arange(n, dtype=torch.float32).unsqueeze(1)
    div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    table = torch.zeros(n, d)
    table[:, 0::2] = torch.sin(pos * div)
    table[:, 1::2] = torch.cos(pos * div)
    return table


class MDM(nn.Module):
    def __init__(self, latent, layers, ffn, heads):
        super().__init__()
        self.input = nn.Linear(FEATURES, latent)
        self.output = nn.Linear(latent, FEATURES)
        self.time_mlp = nn.Sequential(nn.Linear(latent, latent), nn.SiLU(), nn.Linear(latent, latent))
        self.labels = nn.ModuleList([nn.Embedding(n + 1, latent) for n in LABEL_SIZES])
        layer = nn.TransformerEncoderLayer(latent, heads, ffn, dropout=0.1, activation="gelu")
        self.encoder = nn.TransformerEncoder(layer, layers)
        self.register_buffer("positions", sinusoidal(1025, latent))

    def forward(self, x, t, labels):  # x (B, F, D) -> (B, F, D)
        token = self.time_mlp(self.positions[t])
        for k, emb in enumerate(self.labels):
            token = token + emb(labels[:, k])
        frames = self.input(x)
        seq = torch.cat([token.unsqueeze(1), frames], 1) + self.positions[: x.shape[1] + 1].unsqueeze(0)
        h = self.encoder(seq.transpose(0, 1)).transpose(0, 1)  # seq-first, as MDM
        return self.output(h[:, 1:])


def alpha_bar():
    s = 0.008
    f = lambda t: math.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2
    betas = [min(1 - f(i + 1) / f(i), 0.999) for i in range(T)]
    ab, prod = [], 1.0
    for b in betas:
        prod *= 1 - b
        ab.append(prod)
    return betas, ab


def timesteps(n):
    out = []
    for i in range(n):
        t = round((T - 1) * (n - 1 - i) / max(1, n - 1))
        if not out or out[-1] != t:
            out.append(t)
    return out


def sample_steps(model, batch, sampler, total, timed, gen):
    """Runs the reverse process; returns the seconds of each step (the first `timed` steps if
    timed > 0, else all)."""
    betas, ab = alpha_bar()
    ts = timesteps(T if sampler == "ddpm" else total)
    x = torch.randn(batch, FRAMES, FEATURES, generator=gen)
    labels = torch.zeros(batch, len(LABEL_SIZES), dtype=torch.long)
    times = []
    for i, t in enumerate(ts):
        if timed and i >= timed:
            break
        t0 = time.perf_counter()
        tt = torch.full((batch,), t, dtype=torch.long)
        v = model(x, tt, labels)
        a = ab[t]
        a_prev = ab[ts[i + 1]] if i + 1 < len(ts) else 1.0
        x0 = math.sqrt(a) * x - math.sqrt(1 - a) * v
        if sampler == "ddpm":
            c0 = betas[t] * math.sqrt(a_prev) / (1 - a)
            c1 = (1 - a_prev) * math.sqrt(1 - betas[t]) / (1 - a)
            x = c0 * x0 + c1 * x
            if t > 0:
                var = betas[t] * (1 - a_prev) / (1 - a)
                x = x + math.sqrt(var) * torch.randn(x.shape, generator=gen)
        else:
            eps = math.sqrt(1 - a) * x + math.sqrt(a) * v
            x = math.sqrt(a_prev) * x0 + math.sqrt(1 - a_prev) * eps
        times.append(time.perf_counter() - t0)
    return times


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["sample", "train"])
    ap.add_argument("--preset", default="cpu", choices=sorted(PRESETS))
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--sampler", default="ddim", choices=["ddim", "ddpm"])
    ap.add_argument("--total-steps", type=int, default=50, help="DDIM steps of a full run (DDPM: always 1000)")
    ap.add_argument("--timed-steps", type=int, default=0,
                    help="sample: time only this many steps and extrapolate (0: run it all); train: steps timed")
    ap.add_argument("--steps", type=int, default=3, help="train: timed optimizer steps")
    ap.add_argument("--repeats", type=int, default=1, help="sample: full runs, best taken")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch threads (0: torch's default, 1 on these VMs; 2 measured slower, as OpenBLAS's pool "
                         "then competes with torch's)")
    ap.add_argument("--autocast", choices=["off", "bf16"], default="off",
                    help="run the network under torch.autocast('cpu', dtype=torch.bfloat16)")
    args = ap.parse_args(argv)
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = MDM(*PRESETS[args.preset])
    out = {"preset": args.preset, "batch": args.batch, "torch": torch.__version__, "threads": torch.get_num_threads(),
           "autocast": args.autocast}
    if args.autocast == "bf16":
        plain_forward = model.forward

        def forward(*a):
            with torch.autocast("cpu", dtype=torch.bfloat16):
                y = plain_forward(*a)
            out["network_output_dtype"] = str(y.dtype)  # what autocast made of the last product
            return y.float()
        model.forward = forward
    if args.mode == "sample":
        model.eval()
        total = 1000 if args.sampler == "ddpm" else args.total_steps
        with torch.no_grad():
            sample_steps(model, args.batch, args.sampler, total, 2, torch.Generator().manual_seed(1))  # warm-up
            if args.timed_steps:
                times = sorted(sample_steps(model, args.batch, args.sampler, total, args.timed_steps + 1,
                                            torch.Generator().manual_seed(0))[1:])
                per_step = times[len(times) // 2]
                run = per_step * total
                out["timed"] = f"median of {len(times)} steps x {total}"
            else:
                runs = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    sample_steps(model, args.batch, args.sampler, total, 0, torch.Generator().manual_seed(0))
                    runs.append(time.perf_counter() - t0)
                run = min(runs)
                out["timed"] = f"best of {args.repeats} full runs"
        out.update({"sampler": args.sampler, "total_steps": total, "seconds_per_run": run, "samples_per_s": args.batch / run})
    else:
        model.train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        _, ab = alpha_bar()
        ab = torch.tensor(ab)
        x0 = torch.randn(args.batch, FRAMES, FEATURES)
        labels = torch.zeros(args.batch, len(LABEL_SIZES), dtype=torch.long)

        def step():
            t = torch.randint(0, T, (args.batch,))
            eps = torch.randn_like(x0)
            a = ab[t].view(-1, 1, 1)
            x_t = a.sqrt() * x0 + (1 - a).sqrt() * eps
            loss = (model(x_t, t, labels) - x0).square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()

        for _ in range(2):
            step()
        times = []
        for _ in range(args.steps):
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        times.sort()
        out.update({"seconds_per_step": times[len(times) // 2], "steps_per_s": 1 / times[len(times) // 2],
                    "timed": f"median of {args.steps} steps"})
    print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:])
