#!/usr/bin/env python3
"""Writes pytorch_saved_fixture.pt: a genuine torch.save(module.state_dict()) file (zip format,
collections.OrderedDict with _metadata) with a few of the release's key names, for
services/nav/test/state_dict_test.cc (LoadStateDict must read what PyTorch writes).

Needs PyTorch (Debian python3-torch 1.13 was used); it is not a project dependency. It was run
once and its output committed: python3 make_pytorch_fixture.py (in this folder).

Values are closed-form so that the C++ test recomputes them:
  obs_encoder._conv_stem.weight [32, 3, 3, 3] = arange(864) / 864 - 0.5
  obs_encoder._bn0.weight       [32] = 1 + arange(32) / 100
  obs_encoder._bn0.bias         [32] = -arange(32) / 50
  obs_encoder._bn0.running_mean [32] = arange(32) / 10
  obs_encoder._bn0.running_var  [32] = 1 + arange(32) / 5
  obs_encoder._bn0.num_batches_tracked int64 [] = 4242
  decoder.positional_encoding.pos_enc [1, 7, 128]: the release's sinusoid (small LogoNav shape)
"""
import math

import torch
from torch import nn


class Encoder(nn.Module):
    def __init__(self):
        super().__init__()
        self._conv_stem = nn.Conv2d(3, 32, 3, stride=2, bias=False)
        self._bn0 = nn.BatchNorm2d(32, eps=1e-3, momentum=0.01)


class PositionalEncoding(nn.Module):  # as the release's (ViNT) PositionalEncoding
    def __init__(self, d_model, max_seq_len):
        super().__init__()
        pos_enc = torch.zeros(max_seq_len, d_model)
        pos = torch.arange(0, max_seq_len, dtype=torch.float).unsqueeze(1)
        div_term = torch.exp(torch.arange(0, d_model, 2).float() * (-math.log(10000.0) / d_model))
        pos_enc[:, 0::2] = torch.sin(pos * div_term)
        pos_enc[:, 1::2] = torch.cos(pos * div_term)
        self.register_buffer("pos_enc", pos_enc.unsqueeze(0))


class Decoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.positional_encoding = PositionalEncoding(128, 7)


class Fixture(nn.Module):
    def __init__(self):
        super().__init__()
        self.obs_encoder = Encoder()
        self.decoder = Decoder()


def main():
    m = Fixture()
    a = torch.arange(32, dtype=torch.float32)
    with torch.no_grad():
        m.obs_encoder._conv_stem.weight.copy_(
            (torch.arange(864, dtype=torch.float32) / 864 - 0.5).reshape(32, 3, 3, 3))
        bn = m.obs_encoder._bn0
        bn.weight.copy_(1 + a / 100)
        bn.bias.copy_(-a / 50)
        bn.running_mean.copy_(a / 10)
        bn.running_var.copy_(1 + a / 5)
        bn.num_batches_tracked.fill_(4242)
    torch.save(m.state_dict(), "pytorch_saved_fixture.pt")


if __name__ == "__main__":
    main()
