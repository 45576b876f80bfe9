"""hubert.py against transformers.HubertModel (a test-only oracle), plus shape inference and errors.

transformers is used here only as an independent implementation to compare with; the engine itself
never imports it.
"""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from scantalk_addon.errors import AudioError, CheckpointError
from scantalk_addon.net.hubert import Hubert, frame_count, resample_features

import transformers  # test-only oracle (in the dev venv, never imported by the engine)

PREFIX = "audio_encoder."
POS = "encoder.pos_conv_embed.conv."
NEW_G, NEW_V = POS + "parametrizations.weight.original0", POS + "parametrizations.weight.original1"
OLD_G, OLD_V = POS + "weight_g", POS + "weight_v"
REL_TOL = 1e-5


# ------------------------------------------------------------------------------------ helpers
def _config(layers: int, conv: int, ffn: int, pos_kernel: int):
    return transformers.HubertConfig(
        num_hidden_layers=layers,
        hidden_size=768,
        num_attention_heads=12,
        intermediate_size=ffn,
        conv_dim=(conv,) * 7,
        conv_kernel=(10, 3, 3, 3, 3, 2, 2),
        conv_stride=(5, 2, 2, 2, 2, 2, 2),
        conv_bias=False,
        num_conv_pos_embeddings=pos_kernel,
        num_conv_pos_embedding_groups=16,
        feat_extract_norm="group",
        feat_extract_activation="gelu",
        hidden_act="gelu",
        do_stable_layer_norm=False,
        layer_norm_eps=1e-5,
    )


def _randomise(model: torch.nn.Module, seed: int) -> None:
    """Seeded random weights for *every* tensor (no identity LayerNorms, no zero biases), scaled so
    activations stay O(1): a wrong bias, a swapped LN or a wrong scale then changes the output."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in sorted(model.named_parameters()):
            if name.endswith("original0"):  # weight-norm g: per-tap norm of a well-scaled kernel
                fan_in = model.config.hidden_size // 16 * p.shape[-1]
                target = math.sqrt(model.config.hidden_size * model.config.hidden_size // 16 / fan_in)
                p.copy_(target * (0.5 + torch.rand(p.shape, generator=gen)))
            elif p.ndim >= 2:
                fan_in = p[0].numel()
                gain = math.sqrt(2.0) if "conv" in name else 1.0
                p.copy_(torch.randn(p.shape, generator=gen) * (gain / math.sqrt(fan_in)))
            elif "norm" in name and name.endswith("weight"):
                p.copy_(1.0 + 0.2 * torch.randn(p.shape, generator=gen))
            else:
                p.copy_(0.1 * torch.randn(p.shape, generator=gen))


def _to_old_style(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The release's key names: weight_g / weight_v (same tensors: original0 is g, original1 is v)."""
    out = {}
    for k, v in sd.items():
        out[k.replace(NEW_G, OLD_G).replace(NEW_V, OLD_V)] = v
    return out


def _to_new_style(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k.replace(OLD_G, NEW_G).replace(OLD_V, NEW_V): v for k, v in sd.items()}


def _wave(seconds: float, seed: int = 0) -> torch.Tensor:
    """Normalised speech-like test signal: a few tones plus noise, as load_audio would deliver it."""
    gen = torch.Generator().manual_seed(seed)
    t = torch.arange(int(16000 * seconds), dtype=torch.float64) / 16000
    x = torch.sin(2 * math.pi * 220 * t) + 0.5 * torch.sin(2 * math.pi * 1375 * t + 1.0)
    x = x + 0.3 * torch.randn(t.shape, generator=gen, dtype=torch.float64)
    x = (x - x.mean()) / torch.sqrt(x.var(unbiased=False) + 1e-7)
    return x.to(torch.float32)


def _max_rel(ours: torch.Tensor, ref: torch.Tensor) -> float:
    assert ours.shape == ref.shape
    return float((ours - ref).abs().max() / ref.abs().max())


# ------------------------------------------------------------------------------------ fixtures
@pytest.fixture(scope="module")
def base_ref():
    """HuBERT-base (the release's size) in transformers, random weights, eval mode."""
    with torch.device("meta"):  # skip transformers' own (slow) init: _randomise sets every tensor
        model = transformers.HubertModel(_config(layers=12, conv=512, ffn=3072, pos_kernel=128))
    model = model.to_empty(device="cpu").eval()
    assert not list(model.buffers())  # nothing left uninitialised
    _randomise(model, seed=7)
    return model


@pytest.fixture(scope="module")
def base_sd(base_ref) -> dict[str, torch.Tensor]:
    return {PREFIX + k: v for k, v in base_ref.state_dict().items()}


@pytest.fixture(scope="module")
def oracle_sd(oracle_dir) -> dict[str, torch.Tensor]:
    ckpt = torch.load(oracle_dir / "scantalk_random.pth.tar", map_location="cpu", weights_only=True)
    return ckpt["autoencoder_state_dict"]


@pytest.fixture(scope="module")
def oracle_ref(oracle_sd):
    """transformers' HubertModel at the oracle checkpoint's small size, loaded with its weights."""
    model = transformers.HubertModel(_config(layers=2, conv=64, ffn=256, pos_kernel=16)).eval()
    sub = {k[len(PREFIX):]: v for k, v in oracle_sd.items() if k.startswith(PREFIX)}
    model.load_state_dict(_to_new_style(sub), strict=True)
    return model


def _reference_hidden(model, wave: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return model(wave[None]).last_hidden_state[0]


# ------------------------------------------------------------------- agreement with transformers
def test_transformers_state_dict_uses_parametrizations_keys(base_sd) -> None:
    # Guards the premise of the next tests: transformers 5 saves the new-style positional keys.
    assert PREFIX + NEW_G in base_sd and PREFIX + NEW_V in base_sd
    assert PREFIX + OLD_G not in base_sd


@pytest.mark.parametrize("style", ["parametrizations", "weight_g_weight_v"])
def test_hubert_base_matches_transformers_for_both_positional_key_styles(base_ref, base_sd, style) -> None:
    sd = base_sd if style == "parametrizations" else _to_old_style(base_sd)
    hub = Hubert.from_state_dict(sd)
    wave = _wave(1.5)
    ref = _reference_hidden(base_ref, wave)
    ours = hub.encode(hub.extract_features(wave))
    assert ours.dtype == torch.float32
    assert _max_rel(ours, ref) <= REL_TOL


def test_hubert_base_sizes_are_inferred_from_shapes(base_sd) -> None:
    hub = Hubert.from_state_dict(base_sd)
    assert hub.num_layers == 12
    assert hub.hidden_size == 768 and hub.num_heads == 12
    assert hub.conv_dim == 512 and hub.ffn_size == 3072
    assert hub.pos_kernel == 128 and hub.pos_groups == 16
    assert hub.conv_kernels == (10, 3, 3, 3, 3, 2, 2) and hub.conv_strides == (5, 2, 2, 2, 2, 2, 2)
    assert hub.receptive_field == 400


def test_conv_features_match_transformers_feature_extractor(base_ref, base_sd) -> None:
    hub = Hubert.from_state_dict(base_sd)
    wave = _wave(1.0, seed=3)
    with torch.no_grad():
        ref = base_ref.feature_extractor(wave[None])[0].t()
    ours = hub.extract_features(wave)
    assert ours.shape == (49, 512)  # floor((16000 - 400) / 320) + 1 frames at 50 Hz
    assert _max_rel(ours, ref) <= REL_TOL


def test_weight_normalised_positional_kernel_equals_transformers_effective_weight(base_ref, base_sd) -> None:
    hub = Hubert.from_state_dict(_to_old_style(base_sd))
    with torch.no_grad():
        ref = base_ref.encoder.pos_conv_embed.conv.weight  # parametrization computes g * v / ||v||
    assert _max_rel(hub.pos_weight, ref) <= 1e-5  # torch's float32 norm is itself off by ~2e-6
    g = base_sd[PREFIX + NEW_G].double()
    v = base_sd[PREFIX + NEW_V].double()
    norm = v.pow(2).sum(dim=(0, 1), keepdim=True).sqrt()  # per kernel tap, over out and in channels
    assert _max_rel(hub.pos_weight.double(), g * v / norm) <= 1e-7


def test_interpolated_features_then_encoder_match_transformers_in_pipeline_order(base_ref, base_sd) -> None:
    # The reference interpolates 50 Hz features to the animation rate *before* the projection/transformer.
    hub = Hubert.from_state_dict(base_sd)
    wave = _wave(1.3, seed=5)
    feats = hub.extract_features(wave)
    n = frame_count(feats.shape[0], 30)
    ours = hub.encode(resample_features(feats, n))
    with torch.no_grad():
        conv = base_ref.feature_extractor(wave[None])  # (1, C, T50)
        conv = F.interpolate(conv, size=n, mode="linear", align_corners=True).transpose(1, 2)
        ref = base_ref.encoder(base_ref.feature_projection(conv)).last_hidden_state[0]
    assert ours.shape == (n, 768)
    assert _max_rel(ours, ref) <= REL_TOL


def test_oracle_checkpoint_hubert_matches_transformers(oracle_sd, oracle_ref) -> None:
    hub = Hubert.from_state_dict(oracle_sd)
    assert (hub.num_layers, hub.conv_dim, hub.ffn_size, hub.pos_kernel) == (2, 64, 256, 16)
    assert (hub.pos_groups, hub.num_heads) == (16, 12)
    for seconds, seed in [(1.0, 11), (2.0, 12)]:
        wave = _wave(seconds, seed)
        ref = _reference_hidden(oracle_ref, wave)
        ours = hub.encode(hub.extract_features(wave))
        assert _max_rel(ours, ref) <= REL_TOL


def test_oracle_checkpoint_with_parametrizations_keys_gives_identical_output(oracle_sd) -> None:
    a = Hubert.from_state_dict(oracle_sd)
    b = Hubert.from_state_dict(_to_new_style(oracle_sd))
    wave = _wave(0.7, 2)
    torch.testing.assert_close(b.encode(b.extract_features(wave)), a.encode(a.extract_features(wave)), rtol=0, atol=0)


def test_encode_works_under_inference_mode_and_leaves_thread_count_alone(oracle_sd) -> None:
    threads = torch.get_num_threads()
    hub = Hubert.from_state_dict(oracle_sd)
    wave = _wave(0.5, 4)
    plain = hub.encode(hub.extract_features(wave))
    with torch.inference_mode():
        inside = hub.encode(hub.extract_features(wave))
    torch.testing.assert_close(inside, plain, rtol=0, atol=0)
    assert not plain.requires_grad
    assert torch.get_num_threads() == threads


def test_extract_features_accepts_numpy_and_strided_waveforms(oracle_sd) -> None:
    hub = Hubert.from_state_dict(oracle_sd)
    wave = _wave(1.0, 6)
    ref = hub.extract_features(wave)
    torch.testing.assert_close(hub.extract_features(wave.numpy()), ref, rtol=0, atol=0)
    every_other = wave[1::2]  # a view with stride 2 and a storage offset
    torch.testing.assert_close(hub.extract_features(every_other), hub.extract_features(every_other.clone()))


def test_audio_shorter_than_one_hubert_frame_raises_audio_error(oracle_sd) -> None:
    hub = Hubert.from_state_dict(oracle_sd)
    assert hub.extract_features(torch.zeros(400)).shape == (1, 64)
    with pytest.raises(AudioError, match="too short"):
        hub.extract_features(torch.zeros(399))


# --------------------------------------------------------------- checkpoint validation errors
def test_masked_spec_embed_is_optional_and_ignored(oracle_sd) -> None:
    without = {k: v for k, v in oracle_sd.items() if not k.endswith("masked_spec_embed")}
    assert len(without) == len(oracle_sd) - 1
    a, b = Hubert.from_state_dict(oracle_sd), Hubert.from_state_dict(without)
    wave = _wave(0.5, 8)
    torch.testing.assert_close(a.encode(a.extract_features(wave)), b.encode(b.extract_features(wave)), rtol=0, atol=0)


def test_keys_outside_the_prefix_are_not_hubert_and_are_ignored(oracle_sd) -> None:
    assert any(not k.startswith(PREFIX) for k in oracle_sd)  # lstm, encoder, decoder ... live beside it
    Hubert.from_state_dict(oracle_sd)


def test_missing_key_is_named(oracle_sd) -> None:
    key = PREFIX + "encoder.layers.1.feed_forward.output_dense.bias"
    sd = {k: v for k, v in oracle_sd.items() if k != key}
    with pytest.raises(CheckpointError, match="missing " + key.replace(".", r"\.")):
        Hubert.from_state_dict(sd)


def test_missing_positional_conv_is_named(oracle_sd) -> None:
    sd = {k: v for k, v in oracle_sd.items() if "weight_g" not in k}
    with pytest.raises(CheckpointError, match="pos_conv_embed"):
        Hubert.from_state_dict(sd)


def test_wrong_shape_is_reported_with_both_shapes(oracle_sd) -> None:
    key = PREFIX + "encoder.layers.0.attention.q_proj.weight"
    sd = dict(oracle_sd)
    sd[key] = torch.zeros(768, 700)
    with pytest.raises(CheckpointError) as exc:
        Hubert.from_state_dict(sd)
    assert f"{key} has shape (768, 700) but (768, 768) was expected" in str(exc.value)


def test_conv_channel_mismatch_is_reported(oracle_sd) -> None:
    key = PREFIX + "feature_extractor.conv_layers.3.conv.weight"
    sd = dict(oracle_sd)
    sd[key] = torch.zeros(64, 32, 3)
    with pytest.raises(CheckpointError) as exc:
        Hubert.from_state_dict(sd)
    assert f"{key} has shape (64, 32, 3) but (64, 64, 3) was expected" in str(exc.value)


def test_unexpected_key_is_named(oracle_sd) -> None:
    key = PREFIX + "encoder.layers.0.attention.rel_pos_bias.weight"
    sd = dict(oracle_sd)
    sd[key] = torch.zeros(3)
    with pytest.raises(CheckpointError, match="unexpected.*rel_pos_bias"):
        Hubert.from_state_dict(sd)


def test_stray_extra_layer_key_is_unexpected_not_silently_dropped(oracle_sd) -> None:
    key = PREFIX + "encoder.layers.5.final_layer_norm.bias"  # layer 5 of a 2-layer model
    sd = dict(oracle_sd)
    sd[key] = torch.zeros(768)
    with pytest.raises(CheckpointError, match=r"layers\.5\.final_layer_norm\.bias"):
        Hubert.from_state_dict(sd)


def test_state_dict_without_audio_encoder_is_refused(oracle_sd) -> None:
    sd = {k: v for k, v in oracle_sd.items() if not k.startswith(PREFIX)}
    with pytest.raises(CheckpointError, match="audio_encoder"):
        Hubert.from_state_dict(sd)


def test_non_float_tensor_is_refused(oracle_sd) -> None:
    key = PREFIX + "encoder.layer_norm.bias"
    sd = dict(oracle_sd)
    sd[key] = torch.zeros(768, dtype=torch.int64)
    with pytest.raises(CheckpointError, match="not a floating-point"):
        Hubert.from_state_dict(sd)


def test_half_precision_checkpoint_is_upcast_to_float32(oracle_sd) -> None:
    half = {k: (v.half() if k.startswith(PREFIX) else v) for k, v in oracle_sd.items()}
    hub = Hubert.from_state_dict(half)
    assert hub.proj_weight.dtype == torch.float32
    assert hub.encode(hub.extract_features(_wave(0.5))).dtype == torch.float32


# ---------------------------------------------------------------- frame count and interpolation
@pytest.mark.parametrize(
    ("t50", "fps", "expected"),
    [
        (250, 30, 150),
        (249, 30, 149),  # 149.4 truncates
        (250, 25, 125),
        (58, 25, 28),  # 58 / 50 * 25 = 28.999999999999996 in floats: the reference gets 28, not 29
        (205, 30, 122),  # 205 / 50 * 30 = 122.99999999999999 likewise
        (1, 30, 0),
    ],
)
def test_frame_count_reproduces_the_reference_float_expression(t50: int, fps: int, expected: int) -> None:
    assert frame_count(t50, fps) == expected


def test_resample_two_frames_keeps_endpoints_and_interpolates_linearly() -> None:
    feats = torch.tensor([[0.0, 10.0], [1.0, -10.0]])
    out = resample_features(feats, 5)
    expected = torch.tensor([[0.0, 10.0], [0.25, 5.0], [0.5, 0.0], [0.75, -5.0], [1.0, -10.0]])
    torch.testing.assert_close(out, expected, rtol=0, atol=1e-7)


def test_resample_uses_align_corners_true_semantics() -> None:
    # 3 -> 2 frames: align_corners=True picks the first and last frames (False would blend them).
    feats = torch.tensor([[1.0], [2.0], [4.0]])
    torch.testing.assert_close(resample_features(feats, 2), torch.tensor([[1.0], [4.0]]), rtol=0, atol=0)
    # 2 -> 3: the midpoint is the mean of the two frames.
    torch.testing.assert_close(
        resample_features(torch.tensor([[1.0], [3.0]]), 3), torch.tensor([[1.0], [2.0], [3.0]]), rtol=0, atol=0
    )


def test_resample_to_same_length_is_identity_and_keeps_dtype_and_shape() -> None:
    feats = torch.randn(17, 6, generator=torch.Generator().manual_seed(0))
    out = resample_features(feats, 17)
    assert out.shape == (17, 6) and out.dtype == torch.float32
    torch.testing.assert_close(out, feats, rtol=0, atol=1e-6)


def test_resample_down_from_50hz_to_30fps_hits_the_aligned_sample_positions() -> None:
    t50, n = 11, 7
    feats = torch.arange(t50, dtype=torch.float32)[:, None].repeat(1, 3)
    out = resample_features(feats, n)
    positions = torch.arange(n, dtype=torch.float32) * (t50 - 1) / (n - 1)
    torch.testing.assert_close(out[:, 0], positions, rtol=0, atol=1e-5)


def test_resample_rejects_zero_frames() -> None:
    with pytest.raises(ValueError):
        resample_features(torch.zeros(5, 2), 0)
