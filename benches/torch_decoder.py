"""PyTorch CPU baseline for benches/decoder.rs: the same work on the same machine.

    pip install torch            # the CPU wheel from PyPI is enough
    python3 benches/torch_decoder.py [--threads 2] [--checkpoint PATH]

The SDFEst VAE is rebuilt here from method §1.1-1.2 (same state-dict keys as sdfest.vae.sdf_vae.SDFVAE), loaded with
the method §3.6 deterministic weights (tests/fixtures/reference/checkpoints/deterministic_vae.pt), and timed on:
  decoder/forward                   one latent (method §3.6 z), no grad
  decoder/forward_backward_latent   one latent, gradient of sum(sdf * g) w.r.t. the latent only
  vae/train_step_b16                batch 16: encode, reparameterize (fixed eps), decode,
                                    10*L2_small + L2_large + 3*KLD (method §1.3, no point-cloud term), Adam step
Each figure is the median of the timed runs after warm-up, in ms.
"""

import argparse
import os
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_CKPT = os.path.join(HERE, "..", "tests", "fixtures", "reference", "checkpoints", "deterministic_vae.pt")
Z = [-0.4, -0.3, -0.2, -0.1, 0.0, 0.1, 0.2, 0.3]
BATCH = 16


class SDFEncoder(nn.Module):
    def __init__(self, latent=8):
        super().__init__()
        self._features = nn.Sequential(
            nn.Conv3d(1, 4, 3, stride=2), nn.ReLU(),
            nn.Conv3d(4, 8, 3, stride=2), nn.ReLU(),
            nn.Conv3d(8, 16, 3, stride=2), nn.ReLU(),
            nn.Flatten(),
        )
        self.linear_means = nn.Linear(5488, latent)
        self.linear_log_var = nn.Linear(5488, latent)

    def forward(self, x):
        f = self._features(x)
        return self.linear_means(f), self.linear_log_var(f)


class SDFDecoder(nn.Module):
    def __init__(self, latent=8):
        super().__init__()
        self._fc_layers = nn.ModuleList([nn.Linear(latent, 20), nn.Linear(20, 50), nn.Linear(50, 8192)])
        self._conv_layers = nn.ModuleList([
            nn.Conv3d(16, 16, 3), nn.Conv3d(16, 8, 3), nn.Conv3d(8, 4, 3), nn.Conv3d(4, 1, 1),
        ])
        self._in_sizes = [8, 16, 32, 64]

    def forward(self, z):
        x = z
        for fc in self._fc_layers:
            x = F.relu(fc(x))
        x = x.view(-1, 16, 8, 8, 8)
        for i, conv in enumerate(self._conv_layers):
            if x.shape[2] != self._in_sizes[i]:
                x = F.interpolate(x, size=self._in_sizes[i], mode="trilinear", align_corners=False)
            x = conv(x)
            if i < 3:
                x = F.relu(x)
        return x


class SDFVAE(nn.Module):
    def __init__(self):
        super().__init__()
        self.encoder = SDFEncoder()
        self.decoder = SDFDecoder()


def timeit(fn, warmup, runs):
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times), min(times), max(times)


def sphere_targets():
    lin = torch.linspace(-1, 1, 64)
    x, y, z = torch.meshgrid(lin, lin, lin, indexing="ij")
    out = []
    for i in range(BATCH):
        r, cx = 0.3 + 0.03 * i, 0.01 * i
        out.append(torch.sqrt((x - cx) ** 2 + y ** 2 + z ** 2) - r)
    return torch.stack(out)[:, None]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--checkpoint", default=DEFAULT_CKPT)
    ap.add_argument("--runs", type=int, default=30)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)

    vae = SDFVAE()
    vae.load_state_dict(torch.load(args.checkpoint, map_location="cpu"))
    dec = vae.decoder
    z = torch.tensor([Z])
    # Same output gradient as benches/decoder.rs.
    i = torch.arange(64 ** 3, dtype=torch.float32)
    g = (torch.frac(i * 0.618034) - 0.5).reshape(1, 1, 64, 64, 64)

    with torch.no_grad():
        sdf = dec(z)
    print(f"check: sdf[10,20,30] = {sdf[0, 0, 10, 20, 30].item():.7f} (reference float32 3.2452383), sum = {sdf.sum().item():.2f}")

    def forward():
        with torch.no_grad():
            dec(z)

    for p in dec.parameters():
        p.requires_grad_(False)

    def forward_backward():
        zz = z.clone().requires_grad_(True)
        (dec(zz) * g).sum().backward()
        return zz.grad

    for p in dec.parameters():
        p.requires_grad_(True)
    target = sphere_targets()
    weight = torch.where(target.abs() < 0.1, 10.0, 1.0)
    eps = torch.sin(torch.arange(BATCH * 8, dtype=torch.float32) * 0.37).reshape(BATCH, 8)
    opt = torch.optim.Adam(vae.parameters(), lr=1e-3)

    def train_step():
        opt.zero_grad()
        mean, log_var = vae.encoder(target)
        latent = mean + torch.exp(0.5 * log_var) * eps
        e = vae.decoder(latent) - target
        kld = -0.5 * torch.sum(1 + log_var - mean ** 2 - log_var.exp())
        loss = (weight * e * e).sum() + 3.0 * kld
        loss.backward()
        opt.step()

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    for name, fn, runs in [
        ("decoder/forward", forward, args.runs),
        ("decoder/forward_backward_latent", forward_backward, args.runs),
        ("vae/train_step_b16", train_step, max(5, args.runs // 3)),
    ]:
        med, lo, hi = timeit(fn, warmup=3, runs=runs)
        print(f"{name:34s} median {med:8.2f} ms   (min {lo:.2f}, max {hi:.2f}, {runs} runs)")


if __name__ == "__main__":
    main()
