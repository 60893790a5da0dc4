#!/usr/bin/env python3
"""Builds fixtures/official/: the released VRB network's module layout
(networks/model.py, layer.py, traj.py of the public VRB code, as its demo.py
configures it) at reduced widths with random weights, saved with torch.save
as a bare state_dict, plus PyTorch's outputs on three images.

The Rust loader (vrb_model::official) must reproduce these outputs to 1e-4.
Run by hand where PyTorch is installed (pip install torch); CI only reads the
committed files. The layout is written out here, not imported: the released
code needs CUDA at construction (`.cuda()` on its decoder batch norms) and
lang-sam at import.

    python3 scripts/official_fixture.py [--out fixtures/official]
    python3 scripts/official_fixture.py --full --out /tmp/full   # full size, random weights
"""
import argparse
import json
import math
import os

import numpy as np
import torch
from torch import nn
from PIL import Image


def sinusoid(length, dim, shape):
    """The released code's sinusoidal tables (positional_encoding, PositionalEncoding)."""
    pos = torch.arange(length, dtype=torch.float).unsqueeze(1)
    div = torch.exp(torch.arange(0, dim, 2).float() * (-math.log(10000.0) / dim))
    pe = torch.zeros(length, dim)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div)
    return pe.reshape(shape)


class Block(nn.Module):
    """torchvision's BasicBlock: the key names of resnet18's layers."""

    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU()
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        y = self.bn2(self.conv2(self.relu(self.bn1(self.conv1(x)))))
        s = x if self.downsample is None else self.downsample(x)
        return self.relu(y + s)


class ResNet(nn.Module):
    """resnet18 without fc (the released code sets fc to Identity)."""

    def __init__(self, widths):
        super().__init__()
        self.conv1 = nn.Conv2d(3, widths[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(widths[0])
        self.relu = nn.ReLU()
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        cin = widths[0]
        for i, w in enumerate(widths):
            stride = 1 if i == 0 else 2
            setattr(self, f"layer{i + 1}", nn.Sequential(Block(cin, w, stride), Block(w, w, 1)))
            cin = w


class R3M(nn.Module):
    def __init__(self, widths):
        super().__init__()
        self.convnet = ResNet(widths)


def conv_block(cin, cout, k):
    s = nn.Sequential()
    s.add_module("conv", nn.Conv2d(cin, cout, k, 1, (k - 1 + 1) // 2, bias=True))
    s.add_module("norm", nn.BatchNorm2d(cout))
    s.add_module("relu", nn.ReLU())
    return s


class Attn(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.proj_q = nn.Linear(dim, dim, bias=False)
        self.proj_k = nn.Linear(dim, dim, bias=False)
        self.proj_v = nn.Linear(dim, dim, bias=False)
        self.proj = nn.Linear(dim, dim)


class Mlp(nn.Module):
    def __init__(self, dim, hidden):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, dim)


class EncoderBlock(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = Attn(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, 4 * dim)


class TimeEmbed(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.register_buffer("pe", sinusoid(5000, dim, (1, 5000, dim)))


class Encoder(nn.Module):
    def __init__(self, dim, depth):
        super().__init__()
        self.pos_embed = nn.Parameter(torch.zeros(1, 1, dim))
        self.time_embed = TimeEmbed(dim)
        self.encoder_blocks = nn.ModuleList([EncoderBlock(dim) for _ in range(depth)])
        self.norm = nn.LayerNorm(dim)


class PosEnc(nn.Module):
    def __init__(self, length):
        super().__init__()
        self.register_buffer("pe", sinusoid(length, 1, (length, 1, 1)))


class PosVAE(nn.Module):
    def __init__(self, traj, hidden, latent, cond):
        super().__init__()
        self.enc_MLP = nn.Sequential(nn.Linear(traj, hidden), nn.ELU())
        self.linear_means = nn.Linear(hidden, latent)
        self.linear_log_var = nn.Linear(hidden, latent)
        self.pos_enc = PosEnc(traj + 1)
        self.pos_MLP = nn.Sequential(nn.Linear(traj, traj), nn.ELU())
        self.dec_MLP = nn.Sequential(nn.Linear(latent + cond, hidden), nn.ELU(), nn.Linear(hidden, traj))


class HandHead(nn.Module):
    def __init__(self, traj, hidden, latent, cond):
        super().__init__()
        self.cvae = PosVAE(traj, hidden, latent, cond)


class Released(nn.Module):
    """The state_dict layout of VRBModel(resnet18, attn_kp=attn_kp_fc=1, n_maps=5)."""

    def __init__(self, s):
        super().__init__()
        w, m, e, h = s["widths"], s["map"], s["embed"], s["hidden"]
        self.downproject = nn.Linear(w[3], e)
        self.encoder = Encoder(e, s["depth"])
        self.deconv1 = nn.ConvTranspose2d(w[3], w[2], 2, stride=2)
        self.deconv2 = nn.ConvTranspose2d(w[2], w[1], 2, stride=2)
        self.deconv3 = nn.ConvTranspose2d(w[1], s["deconv3"], 2, stride=2)
        self.bn1 = nn.BatchNorm2d(w[2])
        self.bn2 = nn.BatchNorm2d(w[1])
        self.bn3 = nn.BatchNorm2d(s["deconv3"])
        self.r3m = R3M(w)
        self.var_MLP = nn.Sequential(nn.Linear(w[3], h), nn.ELU(), nn.Linear(h, 10))
        self.self_attention = nn.MultiheadAttention(embed_dim=m, num_heads=8, dropout=0.1)
        self.fc_mu = nn.Linear(m, 10)
        self.register_buffer("pos_encoding", sinusoid(110 * 110, m, (110 * 110, 1, m)))
        self.cb1 = conv_block(s["deconv3"], m, 3)
        self.cb2 = conv_block(m, m, 3)
        self.cb3 = conv_block(m, 5, 1)
        self.hand_head = HandHead(10, h, 4, e)

    def forward(self, img):
        """The released encode_img + inference in eval mode, one image at a time."""
        net = self.r3m.convnet
        x = net.maxpool(net.relu(net.bn1(net.conv1(img))))
        c1 = net.layer1(x)
        c2 = net.layer2(c1)
        c3 = net.layer3(c2)
        c4 = net.layer4(c3)
        feat = c4.mean(dim=(2, 3))
        y = torch.relu(self.bn1(self.deconv1(c4)))
        y = torch.relu(self.bn2(self.deconv2(y + c3)))
        y = torch.relu(self.bn3(self.deconv3(y + c2)))
        y = self.cb2(self.cb1(y))
        b, c, hh, ww = y.shape
        flat = y.flatten(2).transpose(1, 2) + self.pos_encoding.transpose(0, 1)[:, : hh * ww]
        # Without batch_first, (B, HW, C) is read as (L=B, N=HW, E=C): at batch 1
        # each pixel attends only to itself.
        a, _ = self.self_attention(flat, flat, flat)
        a = a.transpose(1, 2).reshape(b, c, hh, ww)
        mu = self.fc_mu(a.mean(dim=(2, 3))).view(b, 5, 2)
        t = self.downproject(feat).view(b, 1, -1)
        t = t + self.encoder.pos_embed + self.encoder.time_embed.pe[:, :1]
        for blk in self.encoder.encoder_blocks:
            x2 = blk.norm1(t)
            q = blk.attn.proj_q(x2)
            k = blk.attn.proj_k(x2)
            v = blk.attn.proj_v(x2)
            n = 8
            dh = q.shape[-1] // n
            split = lambda z: z.view(b, -1, n, dh).transpose(1, 2)
            att = torch.softmax(split(q) / dh ** 0.5 @ split(k).transpose(2, 3), dim=-1)
            o = (att @ split(v)).transpose(1, 2).reshape(b, -1, n * dh)
            t = t + blk.attn.proj(o)
            t = t + blk.mlp.fc2(nn.functional.gelu(blk.mlp.fc1(blk.norm2(t))))
        memory = self.encoder.norm(t)[:, 0]
        z = torch.zeros(b, 4)
        traj = self.hand_head.cvae.dec_MLP(torch.cat([z, memory], dim=-1)).view(b, 5, 2)
        return mu, traj


def randomise(model, gen):
    """Random weights, and batch-norm statistics far from (0, 1) so folding them matters."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            if name.endswith("pos_embed"):
                p.copy_(torch.randn(p.shape, generator=gen) * 0.02)
            elif p.dim() > 1:
                fan_in = p[0].numel() if "deconv" not in name else p.shape[0]
                p.copy_(torch.randn(p.shape, generator=gen) * (1.5 / fan_in) ** 0.5)
            else:
                # 1-D weights are the norms' scales; the rest are biases.
                centre = 1.0 if name.endswith("weight") else 0.0
                p.copy_(torch.randn(p.shape, generator=gen) * 0.1 + centre)
        for name, b in model.named_buffers():
            if name.endswith("running_mean"):
                b.copy_(torch.randn(b.shape, generator=gen) * 0.2)
            elif name.endswith("running_var"):
                b.copy_(torch.rand(b.shape, generator=gen) * 0.8 + 0.6)
            elif name.endswith("num_batches_tracked"):
                b.fill_(1250)


def images(n, size, seed):
    """Structured test images: gradients, a bright box and noise."""
    rng = np.random.default_rng(seed)
    out = []
    yy, xx = np.mgrid[0:size, 0:size] / size
    for i in range(n):
        img = np.stack([xx, yy, 0.5 + 0.5 * np.sin(6 * (xx + yy) + i)], axis=-1) * 200
        x0, y0 = rng.integers(0, size // 2, 2)
        img[y0:y0 + size // 4, x0:x0 + size // 3] = rng.integers(120, 255, 3)
        img += rng.normal(0, 12, img.shape)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def normalise(rgb):
    mean = np.array([0.485, 0.456, 0.406])
    std = np.array([0.229, 0.224, 0.225])
    x = (rgb.astype(np.float32) / 255.0 - mean) / std
    return torch.from_numpy(x.astype(np.float32)).permute(2, 0, 1).unsqueeze(0)


def write_partial(model, path):
    """A damaged checkpoint for the loader's errors: the small tensors only
    (the big ones missing), short position tables, `fc_mu.weight` misshapen
    and `deconv1.bias` dropped."""
    sd = {k: v for k, v in model.state_dict().items() if v.numel() <= 20000}
    sd["pos_encoding"] = sinusoid(64, model.fc_mu.weight.shape[1], (64, 1, -1))
    sd["encoder.time_embed.pe"] = sinusoid(8, model.downproject.weight.shape[0], (1, 8, -1))
    w = sd["fc_mu.weight"]
    sd["fc_mu.weight"] = torch.zeros(w.shape[0], w.shape[1] + 1)
    del sd["deconv1.bias"]
    torch.save(sd, path)


SMALL = {"widths": [8, 16, 32, 64], "deconv3": 16, "map": 8, "embed": 16, "depth": 2, "hidden": 24}
FULL = {"widths": [64, 128, 256, 512], "deconv3": 64, "map": 64, "embed": 256, "depth": 6, "hidden": 192}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default="fixtures/official")
    ap.add_argument("--full", action="store_true", help="the released sizes (random weights)")
    args = ap.parse_args()
    sizes = FULL if args.full else SMALL
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1249)
    model = Released(sizes).eval()
    randomise(model, gen)
    os.makedirs(os.path.join(args.out, "images"), exist_ok=True)
    torch.save(model.state_dict(), os.path.join(args.out, "model.pth.tar"))
    cases = []
    for i, rgb in enumerate(images(3, 224, 7)):
        name = f"images/{i}.png"
        Image.fromarray(rgb).save(os.path.join(args.out, name))
        with torch.no_grad():
            mu, traj = model(normalise(rgb))
        cases.append({"image": name, "contacts": mu[0].tolist(), "waypoints": traj[0].tolist()})
    if not args.full:
        write_partial(model, os.path.join(args.out, "partial.pth.tar"))
    meta = {"torch": torch.__version__, "sizes": sizes, "crop": 224, "cases": cases}
    with open(os.path.join(args.out, "expected.json"), "w") as f:
        json.dump(meta, f, indent=1)


if __name__ == "__main__":
    main()
