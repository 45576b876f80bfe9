"""The trainable network (train/network.py): the official function, names and order, exact gradients.

Protects: the official checkpoint keys in the official order (so Adam states index alike); the
official output (oracle) from the training forward; the chunked sparse backward equals one graph
and an independent dense implementation written from the spec; HuBERT's train path equals
transformers' HubertModel; a from-scratch first step moves only decoder.last_lin (spec §b); the
inference engine loads what training writes and computes the same motion.
"""

from __future__ import annotations


import numpy as np
import pytest
import torch
import torch.nn.functional as F

from scantalk_addon.audio.waveform import load_audio
from scantalk_addon.mesh.meshio import load_mesh
from scantalk_addon.mesh.opcache import load_or_compute
from scantalk_addon.net.checkpoint import load_checkpoint
from scantalk_addon.train.losses import Chunked, LossSpec, whole_clip
from scantalk_addon.train.network import (AudioTraining, TrainOperators, TrainScanTalk, step_gradients,
                                          time_mask)
from train_tiny import cut_wav, save_checkpoint, tiny_mesh, tiny_model


def _ops(vertices: np.ndarray, faces: np.ndarray):
    ops, _ = load_or_compute(vertices, faces, 128, use_cache=False)
    return ops, TrainOperators.from_numpy(ops.mass, ops.evals, ops.evecs, ops.grad_x, ops.grad_y)


@pytest.fixture(scope="module")
def tiny_case(tmp_path_factory, oracle_dir):
    """A tiny model, mesh, 0.6 s clip and a target that is not the model's own output."""
    v, f = tiny_mesh()
    raw, ops = _ops(v, f)
    wav = cut_wav(oracle_dir / "speech_b_16k.wav", tmp_path_factory.mktemp("net") / "c.wav", 0.5, 0.6)
    wave = torch.from_numpy(load_audio(wav))
    tpl = torch.from_numpy(v.astype(np.float32))
    n = 18
    gen = torch.Generator().manual_seed(5)
    target = tpl + 0.004 * torch.randn((n, *tpl.shape), generator=gen)
    return {"v": v, "f": f, "raw": raw, "ops": ops, "wave": wave, "tpl": tpl, "target": target,
            "lips": np.arange(10, 50)}


def _grads(model: TrainScanTalk) -> dict[str, torch.Tensor]:
    return {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).detach().norm() / max(float(b.detach().norm()), 1e-30))


def test_state_dict_has_the_official_keys_in_the_official_order(oracle_dir):
    weights = load_checkpoint(oracle_dir / "scantalk_random.pth.tar")
    model = TrainScanTalk.from_weights(weights)
    assert list(model.state_dict()) == list(weights.state)
    for k, v in model.state_dict().items():
        assert torch.equal(v, weights.state[k]), k


def test_training_forward_computes_the_official_output(oracle_dir):
    """Eval mode, the inference frame count: the oracle's expected motion (the official code's)."""
    model = TrainScanTalk.from_weights(load_checkpoint(oracle_dir / "scantalk_random.pth.tar")).eval()
    mesh = load_mesh(oracle_dir / "flame_decimated.ply")
    _, ops = _ops(mesh.vertices, mesh.triangles)
    expected = np.load(oracle_dir / "decimated_speech_a_expected.npy")
    wave = torch.from_numpy(load_audio(oracle_dir / "speech_a_16k.wav"))
    tpl = torch.from_numpy(mesh.vertices.astype(np.float32))
    with torch.no_grad():
        model.clamp_times()
        lat = model.audio_latent(wave, expected.shape[0])
        feats = model.vertex_features(tpl, ops)
        out = torch.cat([model.decode(feats, lat[a:a + 32], ops) for a in range(0, lat.shape[0], 32)]) + tpl
    err = np.abs(out.numpy() - expected)
    assert err.max() <= 1e-5 and np.sqrt((err ** 2).mean()) <= 1e-6


@pytest.mark.parametrize("spec", [LossSpec("mse"), LossSpec("masked"), LossSpec("masked", vertex_velocity=True)])
def test_chunked_backward_equals_one_graph(tiny_case, spec):
    """step_gradients (decoder a few frames at a time) gives the loss and gradients of one graph."""
    c = tiny_case
    one = tiny_model(3).eval()
    pred = one(c["wave"], c["tpl"], c["ops"], c["target"].shape[0])
    terms = whole_clip(spec, pred, c["target"], c["lips"])
    sum(terms.values()).backward()
    chunked = tiny_model(3).eval()
    parts = step_gradients(chunked, c["wave"], c["tpl"], c["target"], c["ops"],
                           Chunked(spec, c["target"].shape[0], c["tpl"].shape[0], c["lips"]), chunk=4)
    for k, v in terms.items():
        assert parts[k] == pytest.approx(float(v.detach()), rel=1e-5), k
    g1, g2 = _grads(one), _grads(chunked)
    assert g1.keys() == g2.keys()
    scale = max(float(g.norm()) for g in g1.values())
    for k in g1:  # relative, except for gradients that are rounding noise (HuBERT's key bias: exactly 0)
        assert float((g2[k] - g1[k]).norm()) <= 1e-4 * float(g1[k].norm()) + 1e-7 * scale, k


def _dense_diffusion_net(state: dict, prefix: str, x: torch.Tensor, raw) -> torch.Tensor:
    """DiffusionNet as spec §5 writes it, per frame, with dense V×V gradients (as the official code
    materialises them): x (T, V, C_in) → (T, V, C_out). Independent of train/network.py."""
    phi = torch.tensor(raw.evecs, dtype=torch.float32)
    mass = torch.tensor(raw.mass, dtype=torch.float32)
    evals = torch.tensor(raw.evals, dtype=torch.float32)
    gx_m = torch.tensor(raw.grad_x.toarray(), dtype=torch.float32)
    gy_m = torch.tensor(raw.grad_y.toarray(), dtype=torch.float32)
    w = {k[len(prefix):]: v for k, v in state.items() if k.startswith(prefix)}
    h = F.linear(x, w["first_lin.weight"], w["first_lin.bias"])
    b = 0
    while f"block_{b}.diffusion.diffusion_time" in w:
        p = f"block_{b}."
        t = torch.clamp(w[p + "diffusion.diffusion_time"], min=1e-8)
        spec = phi.t() @ (h * mass[:, None])
        diff = phi @ (torch.exp(-evals[:, None] * t[None, :]) * spec)
        gx, gy = gx_m @ diff, gy_m @ diff
        a_re, a_im = w[p + "gradient_features.A_re.weight"], w[p + "gradient_features.A_im.weight"]
        b_re = F.linear(gx, a_re) - F.linear(gy, a_im)
        b_im = F.linear(gy, a_re) + F.linear(gx, a_im)
        feat = torch.tanh(gx * b_re + gy * b_im)
        z = torch.cat([h, diff, feat], dim=-1)
        for i in range(3):
            z = F.linear(z, w[p + f"mlp.miniMLP_mlp_layer_{i:03d}.weight"], w[p + f"mlp.miniMLP_mlp_layer_{i:03d}.bias"])
            z = F.relu(z) if i < 2 else z
        h = h + z
        b += 1
    return F.linear(h, w["last_lin.weight"], w["last_lin.bias"])


def test_sparse_step_equals_a_dense_implementation_of_the_spec(tiny_case):
    """Loss and every non-HuBERT gradient of one step against the dense per-frame computation."""
    c = tiny_case
    model = tiny_model(4).eval()
    spec = LossSpec("masked")
    parts = step_gradients(model, c["wave"], c["tpl"], c["target"], c["ops"],
                           Chunked(spec, c["target"].shape[0], c["tpl"].shape[0], c["lips"]), chunk=5)
    ours = _grads(model)

    ref = tiny_model(4).eval()
    state = dict(ref.named_parameters())
    with torch.no_grad():
        lat = ref.audio_latent(c["wave"], c["target"].shape[0])
    lat = lat.detach()  # the audio path is the same module in both; only the mesh part is re-derived
    lat.requires_grad_(False)
    for p in ref.parameters():
        p.grad = None
    latent = ref.lstm(ref.audio_embedding(ref.audio_encoder.encode(
        F.interpolate(ref.audio_encoder.feature_extractor(c["wave"]).t()[None], size=c["target"].shape[0],
                      mode="linear", align_corners=True)[0].t().contiguous()))[None])[0][0]
    f = _dense_diffusion_net(state, "encoder.", c["tpl"][None], c["raw"])[0]  # (V, h)
    t = latent.shape[0]
    comb = torch.cat([f[None].expand(t, -1, -1), latent[:, None, :].expand(-1, f.shape[0], -1)], dim=-1)
    pred = _dense_diffusion_net(state, "decoder.", comb, c["raw"]) + c["tpl"]
    terms = whole_clip(spec, pred, c["target"], c["lips"])
    sum(terms.values()).backward()
    for k, v in terms.items():
        assert parts[k] == pytest.approx(float(v.detach()), rel=1e-5), k
    theirs = _grads(ref)
    for k, g in theirs.items():
        if not k.startswith("audio_encoder."):
            assert _rel(ours[k], g) <= 1e-3, k


def _hf_hubert(model: TrainScanTalk):
    import transformers  # test-only oracle (requirements-test.txt), as in test_hubert.py

    s = model.sizes
    cfg = transformers.HubertConfig(
        num_hidden_layers=s.hubert_layers, hidden_size=s.hidden, num_attention_heads=s.hidden // 64,
        intermediate_size=s.ffn, conv_dim=s.conv_widths, conv_kernel=s.conv_kernels, conv_stride=(5, 2, 2, 2, 2, 2, 2),
        conv_bias=False, num_conv_pos_embeddings=s.pos_kernel, num_conv_pos_embedding_groups=s.pos_groups,
        feat_extract_norm="group", feat_extract_activation="gelu", hidden_act="gelu", do_stable_layer_norm=False,
        layer_norm_eps=1e-5, hidden_dropout=0.0, attention_dropout=0.0, activation_dropout=0.0,
        feat_proj_dropout=0.0, layerdrop=0.0, mask_time_prob=0.0)
    hf = transformers.HubertModel(cfg).eval()
    sd = {k[len("audio_encoder."):]: v for k, v in model.state_dict().items() if k.startswith("audio_encoder.")}
    own = hf.state_dict()
    sd.pop("masked_spec_embed")  # transformers builds it only where SpecAugment is on
    if "encoder.pos_conv_embed.conv.parametrizations.weight.original0" in own:
        sd["encoder.pos_conv_embed.conv.parametrizations.weight.original0"] = sd.pop("encoder.pos_conv_embed.conv.weight_g")
        sd["encoder.pos_conv_embed.conv.parametrizations.weight.original1"] = sd.pop("encoder.pos_conv_embed.conv.weight_v")
    missing, unexpected = hf.load_state_dict(sd, strict=False)
    assert not unexpected and not missing
    return hf


def test_hubert_train_path_equals_transformers(tiny_case):
    """Features → interpolation → projection → encoder: transformers' HubertModel, value and gradient."""
    c = tiny_case
    model = tiny_model(6)
    model.set_audio_training(AudioTraining.off())
    model.train()
    hf = _hf_hubert(model)
    n = c["target"].shape[0]
    ours = model.audio_encoder.encode(F.interpolate(model.audio_encoder.feature_extractor(c["wave"]).t()[None], size=n,
                                                    mode="linear", align_corners=True)[0].t().contiguous())
    feats = hf.feature_extractor(c["wave"][None]).transpose(1, 2)
    feats = F.interpolate(feats.transpose(1, 2), size=n, mode="linear", align_corners=True).transpose(1, 2)
    proj = hf.feature_projection(feats)
    proj = proj[0] if isinstance(proj, tuple) else proj
    theirs = hf.encoder(proj).last_hidden_state[0]
    assert _rel(ours, theirs) <= 1e-5
    weight = torch.randn(theirs.shape, generator=torch.Generator().manual_seed(0))
    (ours * weight).sum().backward()
    (theirs * weight).sum().backward()
    hf_params = dict(hf.named_parameters())
    scale = max(float(p.grad.norm()) for p in hf_params.values() if p.grad is not None)
    for name, p in model.audio_encoder.named_parameters():
        if p.grad is None:
            continue
        key = name.replace("weight_g", "parametrizations.weight.original0").replace(
            "weight_v", "parametrizations.weight.original1") if name not in hf_params else name
        g = hf_params[key].grad
        assert float((p.grad - g).norm()) <= 1e-4 * float(g.norm()) + 1e-7 * scale, name


def test_train_mode_without_audio_randomness_equals_eval_mode(tiny_case):
    c = tiny_case
    model = tiny_model(7)
    model.set_audio_training(AudioTraining.off())
    with torch.no_grad():
        a = model.train()(c["wave"], c["tpl"], c["ops"], 12)
        b = model.eval()(c["wave"], c["tpl"], c["ops"], 12)
    assert torch.equal(a, b)


def test_train_mode_audio_randomness_is_drawn_from_the_given_generators(tiny_case):
    c = tiny_case
    model = tiny_model(8).train()

    def run(seed: int) -> torch.Tensor:
        torch.manual_seed(seed)
        with torch.no_grad():
            return model(c["wave"], c["tpl"], c["ops"], 30, np.random.default_rng(seed))

    assert torch.equal(run(1), run(1))
    assert not torch.equal(run(1), run(2))


def test_time_mask_draws_spans_of_ten_frames_at_least_twice():
    cfg = AudioTraining()
    mask = time_mask(120, cfg, np.random.default_rng(0))
    assert 20 <= mask.sum() <= 120 * 0.5
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(int), 0]))
    assert all((b - a) % 10 == 0 for a, b in zip(edges[::2], edges[1::2]))
    assert not time_mask(9, cfg, np.random.default_rng(0)).any()


def test_from_scratch_first_step_moves_only_the_decoders_last_layer(tiny_case, tmp_path):
    """Spec §b: the zero last_lin makes the first gradient non-zero for decoder.last_lin only, and
    Adam's first step then moves only it (zero gradients move nothing)."""
    c = tiny_case
    weights = load_checkpoint(save_checkpoint(tiny_model(9), tmp_path / "w.pth.tar"))
    model = TrainScanTalk.from_weights(weights, keep="audio")
    model.set_trainable("all")
    model.set_audio_training(AudioTraining.off())
    model.train()
    optim = torch.optim.Adam(model.parameters(), lr=1e-4)
    step_gradients(model, c["wave"], c["tpl"], c["target"], c["ops"],
                   Chunked(LossSpec("mse"), c["target"].shape[0], c["tpl"].shape[0]))
    # the forward clamped the constructor's zero diffusion times to 1e-8, in place (as the official)
    assert float(model.decoder.block_0.diffusion.diffusion_time.detach().min()) == pytest.approx(1e-8)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    nonzero = {n for n, p in model.named_parameters() if p.grad is not None and bool(p.grad.abs().sum() > 0)}
    assert nonzero == {"decoder.last_lin.weight", "decoder.last_lin.bias"}
    optim.step()
    moved = {k for k, v in model.state_dict().items() if not torch.equal(v, before[k])}
    assert moved == {"decoder.last_lin.weight", "decoder.last_lin.bias"}


def test_inference_engine_runs_a_checkpoint_the_trainer_wrote(tiny_case, tmp_path):
    from scantalk_addon.net.diffusion_net import SpectralOperators
    from scantalk_addon.net.model import ScanTalk

    c = tiny_case
    model = tiny_model(10).eval()
    path = save_checkpoint(model, tmp_path / "t.pth.tar")
    engine = ScanTalk.from_checkpoint(path)
    raw = c["raw"]
    sops = SpectralOperators.from_numpy(raw.mass, raw.evals, raw.evecs, raw.grad_x, raw.grad_y)
    latent = engine.audio_latent(c["wave"], 30)
    disp = engine.displacements(c["tpl"], latent, sops)
    with torch.no_grad():
        ours = model(c["wave"], c["tpl"], c["ops"], latent.shape[0]) - c["tpl"]
    assert float((disp - ours).abs().max()) <= 1e-5 * max(1.0, float(ours.abs().max()))
