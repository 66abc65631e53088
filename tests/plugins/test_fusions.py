"""Fusions: the update gate's equations with hand-set weights, ConvGRU and replace."""

from __future__ import annotations

import math

import torch

from filterkit.filter.interfaces import FeatureInfo
from filterkit.registry import build

INFO = FeatureInfo(channels=3, stride=8)


def test_gate_is_the_papers_update_gate():
    gate = build("fusions", "gate", {"bias_init": math.log(3.0)}, feature_info=INFO)
    s, h = torch.rand(2, 3, 4, 5), torch.rand(2, 3, 4, 5)
    for conv in (gate.conv_s[-1], gate.conv_h[-1]):  # Conv_s = Conv_h = 0: u = sigmoid(b) = 0.75
        torch.nn.init.zeros_(conv.weight)
    out = gate(s, h)
    assert torch.allclose(out.intermediates["update_gate"], torch.full_like(s, 0.75))
    assert torch.allclose(out.state, 0.75 * s + 0.25 * h)  # s_t = u * s_full + (1 - u) * h_t


def test_gate_reads_both_inputs():
    torch.manual_seed(0)
    gate = build("fusions", "gate", {"depth": 1}, feature_info=INFO)
    s, h = torch.rand(1, 3, 4, 5), torch.rand(1, 3, 4, 5)
    with torch.no_grad():
        u = torch.sigmoid(gate.conv_s(s) + gate.conv_h(h) + gate.bias.view(1, 3, 1, 1))
    out = gate(s, h)
    assert torch.allclose(out.intermediates["update_gate"], u)
    assert not torch.allclose(gate(s, torch.rand(1, 3, 4, 5)).intermediates["update_gate"], u)
    assert sum(p.numel() for p in build("fusions", "gate", {}, feature_info=FeatureInfo(256, 8)).parameters()) \
        == 4 * 256 * 256 * 9 + 2 * 2 * 256 + 256  # two blocks of two 3x3 convs (2.4M; paper 2.6M)


def test_convgru_is_a_gru_over_the_state():
    torch.manual_seed(0)
    fusion = build("fusions", "convgru", {}, feature_info=INFO)
    s, h = torch.rand(1, 3, 4, 5), torch.rand(1, 3, 4, 5)
    gru = fusion.gru
    with torch.no_grad():
        hx = torch.cat([s, h], dim=1)
        z, r = torch.sigmoid(gru.convz(hx)), torch.sigmoid(gru.convr(hx))
        q = torch.tanh(gru.convq(torch.cat([r * s, h], dim=1)))
    assert torch.allclose(fusion(s, h).state, (1 - z) * s + z * q)


def test_replace_forgets():
    fusion = build("fusions", "replace", {}, feature_info=INFO)
    h = torch.rand(1, 3, 4, 5)
    out = fusion(torch.rand(1, 3, 4, 5), h)
    assert out.state is h and out.intermediates == {}
    assert list(fusion.parameters()) == []
