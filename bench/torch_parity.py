#!/usr/bin/python3
"""The Python half of the PyTorch parity and speed check (issue 18 item 5; a benchmark, not a test).

Loads the weights.pt that bench/torch_parity.cc wrote for each network into a Python transcription
of the authors' release's classes (MBRA's ExAug_dist_delay and LogoNav's IL_gps: efficientnet_pytorch's
EfficientNet-B0 with static "same" padding, ViNT's MultiLayerDecoder on torch.nn.TransformerEncoder),
strictly by name, runs the inputs of io.pt through it in eval mode under torch.inference_mode at the
same batch and threads, and reports the largest difference from the C++ outputs and the ratio of
PyTorch eager's time per forward pass to ours (> 1: ours is faster), then the same ratio for each
part of the pass (cpp.json's parts: the obs encoder, MBRA's goal encoder, the decoder from the
tokens on), to tell where a difference comes from. When cpp.json's malloc is "reuse" this process
sets glibc's allocator up as the C++ side did (mallopt, nav::ReuseLargeAllocations), so that both
run on the same allocator setup.

  bench/torch_parity.py DIR [--iterations 5]

Needs Debian's python3-torch (not a project dependency). The transcription is written from the
architecture in services/nav/include/nav/networks.h; it uses torch's own TransformerEncoderLayer,
so the attention and layer norms are checked against PyTorch's implementation, not ours.
"""
import argparse
import ctypes
import json
import math
import os
import subprocess
import sys
import time

import torch
from torch import nn
import torch.nn.functional as F

CONTEXT = 6
STEPS = 8
PAST = 6

# EfficientNet-B0: (repeats, kernel, stride, expand, in, out) per stage.
B0_STAGES = [(1, 3, 1, 1, 32, 16), (2, 3, 2, 6, 16, 24), (2, 5, 2, 6, 24, 40), (3, 3, 2, 6, 40, 80),
             (3, 5, 1, 6, 80, 112), (4, 5, 2, 6, 112, 192), (1, 3, 1, 6, 192, 320)]
BN = dict(eps=1e-3, momentum=0.01)


def same_pad(size, kernel, stride):
    out = (size + stride - 1) // stride
    total = max((out - 1) * stride + kernel - size, 0)
    return (total // 2, total - total // 2)


class StaticSamePadConv(nn.Conv2d):
    """A convolution with the TF-"same" zero padding for a fixed input size (the release's
    Conv2dStaticSamePadding, which pads for the 224 px global image size whatever the input)."""

    def __init__(self, cin, cout, kernel, stride=1, groups=1, bias=False, image_size=None):
        super().__init__(cin, cout, kernel, stride=stride, groups=groups, bias=bias)
        lo, hi = same_pad(image_size, kernel, stride) if image_size else (0, 0)
        self.pad = (lo, hi, lo, hi)

    def forward(self, x):
        return super().forward(F.pad(x, self.pad) if any(self.pad) else x)


class MBConvBlock(nn.Module):
    def __init__(self, cin, cout, kernel, stride, expand, image_size, drop_connect):
        super().__init__()
        mid = cin * expand
        self.has_expand = expand != 1
        self.skip = stride == 1 and cin == cout
        self.drop_connect = drop_connect
        if self.has_expand:
            self._expand_conv = nn.Conv2d(cin, mid, 1, bias=False)
            self._bn0 = nn.BatchNorm2d(mid, **BN)
        self._depthwise_conv = StaticSamePadConv(mid, mid, kernel, stride, groups=mid, image_size=image_size)
        self._bn1 = nn.BatchNorm2d(mid, **BN)
        squeezed = max(1, int(cin * 0.25))
        self._se_reduce = nn.Conv2d(mid, squeezed, 1)
        self._se_expand = nn.Conv2d(squeezed, mid, 1)
        self._project_conv = nn.Conv2d(mid, cout, 1, bias=False)
        self._bn2 = nn.BatchNorm2d(cout, **BN)

    def forward(self, inputs):
        x = inputs
        if self.has_expand:
            x = F.silu(self._bn0(self._expand_conv(x)))
        x = F.silu(self._bn1(self._depthwise_conv(x)))
        s = self._se_expand(F.silu(self._se_reduce(F.adaptive_avg_pool2d(x, 1))))
        x = torch.sigmoid(s) * x
        x = self._bn2(self._project_conv(x))
        if self.skip:
            x = x + inputs  # drop-connect is training-only
        return x


class EfficientNetB0(nn.Module):
    def __init__(self, in_channels, image_size=224):
        super().__init__()
        self._conv_stem = StaticSamePadConv(in_channels, 32, 3, 2, image_size=image_size)
        self._bn0 = nn.BatchNorm2d(32, **BN)
        size = math.ceil(image_size / 2)
        blocks, index, n = [], 0, sum(s[0] for s in B0_STAGES)
        for repeats, kernel, stride, expand, cin, cout in B0_STAGES:
            for r in range(repeats):
                s = stride if r == 0 else 1
                blocks.append(MBConvBlock(cin if r == 0 else cout, cout, kernel, s, expand, size,
                                          0.2 * index / n))
                size = math.ceil(size / s)
                index += 1
        self._blocks = nn.ModuleList(blocks)
        self._conv_head = nn.Conv2d(320, 1280, 1, bias=False)
        self._bn1 = nn.BatchNorm2d(1280, **BN)
        self._avg_pooling = nn.AdaptiveAvgPool2d(1)
        self._dropout = nn.Dropout(0.2)
        self._fc = nn.Linear(1280, 1000)  # kept for the names, never called

    def extract_features(self, x):
        x = F.silu(self._bn0(self._conv_stem(x)))
        for block in self._blocks:
            x = block(x)
        return F.silu(self._bn1(self._conv_head(x)))

    def forward(self, x):
        return self._dropout(self._avg_pooling(self.extract_features(x)).flatten(1))


class PositionalEncoding(nn.Module):
    def __init__(self, d_model, tokens):
        super().__init__()
        pe = torch.zeros(tokens, d_model)
        pos = torch.arange(0, tokens, dtype=torch.float).unsqueeze(1)
        div = torch.exp(torch.arange(0, d_model, 2).float() * (-math.log(10000.0) / d_model))
        pe[:, 0::2] = torch.sin(pos * div)
        pe[:, 1::2] = torch.cos(pos * div)
        self.register_buffer("pos_enc", pe.unsqueeze(0))

    def forward(self, x):
        return x + self.pos_enc[:, :x.size(1), :]


class MultiLayerDecoder(nn.Module):
    def __init__(self, d_model, tokens, widths, heads=4, layers=4, ff=4096, dropout=0.1):
        super().__init__()
        self.positional_encoding = PositionalEncoding(d_model, tokens)
        self.sa_layer = nn.TransformerEncoderLayer(d_model, heads, ff, dropout, activation="gelu",
                                                   batch_first=True, norm_first=True)
        self.sa_decoder = nn.TransformerEncoder(self.sa_layer, num_layers=layers)
        dims = [tokens * d_model] + widths
        self.output_layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims, dims[1:]))

    def forward(self, x):
        x = self.sa_decoder(self.positional_encoding(x)).flatten(1)
        for layer in self.output_layers:
            x = F.relu(layer(x))
        return x


def frame_major(obs):
    """obs [B, 18, H, W] -> the context frames as one batch [6B, 3, H, W], frame-major."""
    b = obs.size(0)
    frames = obs.reshape(b, CONTEXT, 3, obs.size(2), obs.size(3)).transpose(0, 1)
    return frames.reshape(CONTEXT * b, 3, obs.size(2), obs.size(3))


def sample_major(tokens, b):
    return tokens.reshape(CONTEXT, b, -1).transpose(0, 1)


def encode_frames(encoder, compress, obs):
    return sample_major(compress(encoder(frame_major(obs))), obs.size(0))


class MBRA(nn.Module):
    """The relabeler: 6 obs tokens, a goal token (newest frame + goal image), radius, delay and 12
    past commands each repeated to a d_model-wide token; sigmoid actions scaled to the release's
    0.5 m/s / 1 rad/s range."""

    def __init__(self, d_model=1024):
        super().__init__()
        self.obs_encoder = EfficientNetB0(3)
        self.goal_encoder = EfficientNetB0(6)
        self.compress_obs_enc = nn.Linear(1280, d_model)
        self.compress_goal_enc = nn.Linear(1280, d_model)
        self.decoder = MultiLayerDecoder(d_model, CONTEXT + 1 + 2 + 2 * PAST, [d_model, 256, 128, 64, 32])
        self.action_predictor = nn.Sequential(nn.Linear(32, 32))
        self.dist_predictor = nn.Sequential(nn.Linear(32, 1))
        self.d_model = d_model

    def forward(self, obs, goal_img, robot_size, delay, vel_past):
        obs_tokens = encode_frames(self.obs_encoder, self.compress_obs_enc, obs)
        goal = self.goal_tokens(torch.cat([obs[:, 15:18], goal_img], 1))
        return self.from_tokens(obs_tokens, goal, robot_size, delay, vel_past)

    # The parts that torch_parity.cc times on their own (MbraNet's split forwards).
    def obs_tokens(self, frames):
        return self.compress_obs_enc(self.obs_encoder(frames))

    def goal_tokens(self, newest_and_goal):
        return self.compress_goal_enc(self.goal_encoder(newest_and_goal))

    def from_tokens(self, obs_tokens, goal, robot_size, delay, vel_past):
        b, d = obs_tokens.size(0), self.d_model
        tokens = torch.cat([obs_tokens, goal.unsqueeze(1), robot_size.expand(b, 1, d), delay.expand(b, 1, d),
                            vel_past.expand(b, 2 * PAST, d)], 1)
        h = self.decoder(tokens)
        a = torch.sigmoid(self.action_predictor(h))
        return 0.5 * a[:, 0:STEPS], 1.0 * 2 * (a[:, STEPS:2 * STEPS] - 0.5), self.dist_predictor(h)


class LogoNav(nn.Module):
    """The policy: 6 obs tokens and the goal pose's token; 8 (dx, dy, cos, sin) steps, the xy
    summed over the steps and the (cos, sin) normalized."""

    def __init__(self, d_model=1024):
        super().__init__()
        self.obs_encoder = EfficientNetB0(3)
        self.compress_obs_enc = nn.Linear(1280, d_model)
        self.decoder = MultiLayerDecoder(d_model, CONTEXT + 1, [d_model, 256, 128, 64, 32])
        self.action_predictor = nn.Sequential(nn.Linear(32, 4 * STEPS))
        self.local_goal = nn.Sequential(nn.Linear(4, d_model))

    def forward(self, obs, goal_pose):
        return self.from_tokens(encode_frames(self.obs_encoder, self.compress_obs_enc, obs), goal_pose)

    def obs_tokens(self, frames):
        return self.compress_obs_enc(self.obs_encoder(frames))

    def from_tokens(self, obs_tokens, goal_pose):
        h = self.decoder(torch.cat([obs_tokens, self.local_goal(goal_pose).unsqueeze(1)], 1))
        raw = self.action_predictor(h).reshape(obs_tokens.size(0), STEPS, 4)
        return torch.cat([torch.cumsum(raw[..., :2], 1), F.normalize(raw[..., 2:], dim=-1)], 2)


def reuse_large_allocations():
    """What torch_parity --malloc reuse did to its own process (nav::ReuseLargeAllocations):
    glibc's allocator keeps large freed blocks for reuse instead of unmapping them."""
    M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4
    libc = ctypes.CDLL("libc.so.6")
    if not (libc.mallopt(M_MMAP_MAX, 0) and libc.mallopt(M_TRIM_THRESHOLD, 1 << 30)):
        sys.exit("torch_parity.py: mallopt failed")


def timed(iterations, fn):
    fn()
    s = []
    for _ in range(iterations):
        t0 = time.perf_counter()
        fn()
        s.append(time.perf_counter() - t0)
    s.sort()
    return s[len(s) // 2]


def time_parts(iterations, net, model, inputs):
    """The median seconds of each part of the forward pass, as torch_parity.cc times them."""
    obs, b = inputs[0], inputs[0].size(0)
    frames = frame_major(obs)
    tokens = sample_major(model.obs_tokens(frames), b)
    parts = {"obs_encoder": timed(iterations, lambda: model.obs_tokens(frames))}
    if net == "mbra":
        pair = torch.cat([obs[:, 15:18], inputs[1]], 1)
        goal = model.goal_tokens(pair)
        parts["goal_encoder"] = timed(iterations, lambda: model.goal_tokens(pair))
        parts["decoder"] = timed(iterations, lambda: model.from_tokens(tokens, goal, *inputs[2:]))
    else:
        parts["decoder"] = timed(iterations, lambda: model.from_tokens(tokens, inputs[1]))
    return parts


def report(args, **row):
    cmd = [os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scripts", "bench-report"), "add"]
    for k, v in row.items():
        cmd += [f"--{k.replace('_', '-')}", str(v)]
    subprocess.run(cmd, check=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dir")
    p.add_argument("--iterations", type=int, default=5)
    args = p.parse_args()
    worst = 0.0
    for net in ("mbra", "logonav"):
        d = os.path.join(args.dir, net)
        if not os.path.isdir(d):
            continue
        cpp = json.load(open(os.path.join(d, "cpp.json")))
        if cpp["size"] != "paper":
            sys.exit(f"torch_parity.py: {d}: only the paper networks are transcribed, not {cpp['size']}")
        torch.set_num_threads(cpp["threads"])
        if cpp.get("malloc") == "reuse":
            reuse_large_allocations()
        model = MBRA() if net == "mbra" else LogoNav()
        state = torch.load(os.path.join(d, "weights.pt"), map_location="cpu", weights_only=True)
        model.load_state_dict(state, strict=True)
        model.eval()
        io = torch.load(os.path.join(d, "io.pt"), map_location="cpu", weights_only=True)
        if net == "mbra":
            inputs = [io[k] for k in ("obs", "goal_img", "robot_size", "delay", "vel_past")]
            expected = [io["out_v"], io["out_w"], io["out_dist"]]
        else:
            inputs = [io["obs"], io["goal_pose"]]
            expected = [io["out_actions"]]
        with torch.inference_mode():
            got = model(*inputs)
            got = list(got) if isinstance(got, tuple) else [got]
            diff = max((g - e).abs().max().item() for g, e in zip(got, expected))
            scale = max(e.abs().max().item() for e in expected)
            py_s = timed(args.iterations, lambda: model(*inputs))
            py_parts = time_parts(args.iterations, net, model, inputs)
        worst = max(worst, diff)
        ratio = py_s / cpp["median_s"]
        what = f"paper {'MBRA' if net == 'mbra' else 'LogoNav'} forward, batch {cpp['batch']}, {cpp['threads']} thread(s)"
        if cpp.get("malloc", "default") != "reuse":
            what += ", default malloc"
        print(f"{what}: largest |C++ - PyTorch| {diff:.3g} (outputs up to {scale:.3g}); "
              f"PyTorch eager {py_s * 1e3:.1f} ms, C++ {cpp['median_s'] * 1e3:.1f} ms: ours {ratio:.2f}x PyTorch's speed")
        for part, cpp_s in cpp.get("parts", {}).items():
            print(f"  {part}: PyTorch eager {py_parts[part] * 1e3:.1f} ms, C++ {cpp_s * 1e3:.1f} ms: "
                  f"ours {py_parts[part] / cpp_s:.2f}x")
        command = (f"scripts/bench parity (torch_parity --batch {cpp['batch']} --threads {cpp['threads']} "
                   f"--malloc {cpp.get('malloc', 'default')} + bench/torch_parity.py)")
        report(args, path=f"{what}: largest output difference from PyTorch", value=f"{diff:.6g}", unit="",
               target="<= 1e-4 (float32)", command=command)
        report(args, path=f"{what}: C++ ms per pass", value=f"{cpp['median_s'] * 1e3:.3f}", unit="ms",
               anchor="PyTorch eager ms", anchor_value=f"{py_s * 1e3:.3f}", target="ratio <= 1 (as fast as PyTorch or faster)",
               command=command)
        report(args, path=f"{what}: speed vs PyTorch eager", value=f"{ratio:.4f}", unit="x",
               target=">= 1.0x", command=command)
    if worst > 1e-4:
        print(f"torch_parity.py: outputs differ by {worst:.3g} > 1e-4", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
