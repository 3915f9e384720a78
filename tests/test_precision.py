"""learner_precision: bf16's update against fp32's on the same batch and weights, what stays float32,
Gram-Schmidt's orthonormality under bf16, and the fp32 path unchanged by the setting."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns

from rllib_moore.algorithms import MTPPOConfig, MTSACConfig
from rllib_moore.envs import TASK_ID, get_task_set
from rllib_moore.modules import heads, mixing, network
from rllib_moore.modules.fast import mixing as fast_mixing
from rllib_moore.modules.fast import network as fast_network
from rllib_moore.modules import sac_module as out
from rllib_moore.modules.gram_schmidt import gram_schmidt
from rllib_moore.modules import precision
from rllib_moore.modules.precision import forward_precision
from rllib_moore.rules import SettingError

pytestmark = pytest.mark.usefixtures("ray_local")
ROWS_PER_TASK = 16


def sac_learner(precision: str):
    """An MT10 MOORE-SAC learner (k = 4, the paper's network) of this precision, seed 0."""
    cfg = MTSACConfig().environment("metaworld/MT10-rand").rl_module(
        model_config={"method": "moore", "num_experts": 4})
    cfg.update_from_dict({"learner_precision": precision, "seed": 0, "batch_size_per_task": ROWS_PER_TASK})
    cfg.validate()
    return cfg.build_learner(env=get_task_set("metaworld/MT10-rand").make(0))


@pytest.fixture(scope="module")
def learners():
    """fp32 and bf16 SAC learners with the same weights."""
    fp32, bf16 = sac_learner("fp32"), sac_learner("bf16")
    bf16.module.set_state(fp32.module.get_state())
    return fp32, bf16


def sac_batch(seed: int = 0) -> dict:
    """A learner batch of ROWS_PER_TASK transitions of each MT10 task (tensors, grouped by task)."""
    rng = np.random.default_rng(seed)
    n = 10 * ROWS_PER_TASK
    columns = {
        Columns.OBS: rng.normal(size=(n, 39)), Columns.NEXT_OBS: rng.normal(size=(n, 39)),
        Columns.ACTIONS: rng.uniform(-1, 1, (n, 4)), Columns.REWARDS: rng.uniform(0, 10, n),
        Columns.TERMINATEDS: np.zeros(n),
    }
    batch = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in columns.items()}
    batch[TASK_ID] = torch.arange(10).repeat_interleave(ROWS_PER_TASK)
    return {DEFAULT_MODULE_ID: batch}


def sac_step(learner, batch: dict) -> tuple[dict, dict, dict]:
    """(forward outputs, losses, gradients per optimiser) of one update, as the learner computes them."""
    torch.manual_seed(0)  # the same reparameterisation noise in every precision
    with learner.forward_precision():
        fwd = learner.module.forward_train(batch)
    total = learner.compute_losses(fwd_out=fwd, batch=batch)
    losses = {k: float(learner.metrics.peek((DEFAULT_MODULE_ID, k)).detach()) for k in ("critic_loss", "actor_loss", "alpha_loss")}
    grads = learner.compute_gradients(total)
    per_optimiser = {
        name: torch.cat([grads[ref].flatten() for ref in learner._optimizer_parameters[optim] if ref in grads])
        for name, optim in learner.get_optimizers_for_module(DEFAULT_MODULE_ID)
    }
    return fwd[DEFAULT_MODULE_ID], losses, per_optimiser


def test_learner_precision_is_a_checked_setting():
    for cfg in (MTSACConfig(), MTPPOConfig()):
        assert cfg.learner_precision == "fp32"
        assert cfg.update_from_dict({"learner_precision": "bf16"}).learner_precision == "bf16"
        assert cfg.multitask(learner_precision="fp32").learner_precision == "fp32"
        assert cfg.update_from_dict({"learner_precision": "auto"}).learner_precision == "auto"
        with pytest.raises(SettingError, match="learner_precision"):
            cfg.update_from_dict({"learner_precision": "fp16"})


@pytest.mark.parametrize("amx, avx512_bf16, expected", [
    (True, False, "bf16"), (False, True, "bf16"), (False, False, "fp32")])
def test_auto_precision_is_bf16_only_on_cpus_with_bf16_matmul_hardware(monkeypatch, amx, avx512_bf16, expected):
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    assert precision.resolve_precision("auto", "cpu") == expected
    assert precision.resolve_precision("fp32", "cpu") == "fp32"  # explicit settings stay as they are
    assert precision.resolve_precision("bf16", "cpu") == "bf16"


def test_bf16_without_bf16_hardware_warns_that_it_is_emulated(monkeypatch, caplog):
    monkeypatch.setattr(precision, "has_native_bf16", lambda device_type: False)
    with caplog.at_level("WARNING", logger=precision.__name__):
        assert precision.resolve_precision("bf16", "cpu") == "bf16"
    assert "emulates bf16" in caplog.text and "'auto' or 'fp32'" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger=precision.__name__):
        precision.resolve_precision("auto", "cpu")
    assert not caplog.text


def test_a_learner_runs_the_precision_resolved_when_it_was_built(learners):
    for learner, expected in zip(learners, ("fp32", "bf16")):
        assert learner.precision == expected  # resolve_precision's value (auto would be resolved here)
        with learner.forward_precision():
            assert torch.is_autocast_enabled("cpu") == (expected == "bf16")


def test_bf16_update_is_fp32_within_a_few_percent(learners):
    fp32, bf16 = learners
    batch = sac_batch()
    fwd_a, losses_a, grads_a = sac_step(fp32, batch)
    fwd_b, losses_b, grads_b = sac_step(bf16, batch)
    # What the losses read comes out of the float32 heads.
    for key in (out.Q1, out.Q2, out.NEW_ACTION_LOGP, out.Q_NEW_ACTION, out.TARGET_Q_NEXT, out.NEXT_LOGP):
        assert fwd_b[key].dtype == torch.float32, key
    for key, value in losses_a.items():
        assert losses_b[key] == pytest.approx(value, rel=0.03, abs=1e-3), key
    for name, grad in grads_a.items():
        assert grads_b[name].dtype == torch.float32
        error = (grads_b[name] - grad).norm() / grad.norm()
        assert error < 0.05, f"{name}: relative gradient error {error:.3f}"
    # The bf16 matmuls did run: bf16's gradients are not fp32's to float32 rounding.
    assert (grads_b["critic"] - grads_a["critic"]).norm() / grads_a["critic"].norm() > 1e-4


def test_master_weights_and_optimiser_state_stay_float32(learners):
    _, bf16 = learners
    from ray.rllib.policy.sample_batch import MultiAgentBatch, SampleBatch

    batch = {k: v.numpy() for k, v in sac_batch(seed=1)[DEFAULT_MODULE_ID].items()}
    bf16.update(batch=MultiAgentBatch({DEFAULT_MODULE_ID: SampleBatch(batch)}, env_steps=len(batch[TASK_ID])),
                minibatch_size=len(batch[TASK_ID]), num_epochs=1)
    module = bf16.module[DEFAULT_MODULE_ID]
    assert all(p.dtype == torch.float32 for p in module.parameters())
    for _, optim in bf16.get_optimizers_for_module(DEFAULT_MODULE_ID):
        states = list(optim.state.values())
        assert states and all(s["exp_avg"].dtype == s["exp_avg_sq"].dtype == torch.float32 for s in states)
    assert not torch.is_autocast_enabled("cpu")  # the update leaves no autocast behind


def test_gram_schmidt_is_orthonormal_under_bf16():
    u = torch.randn(256, 4, 400, generator=torch.Generator().manual_seed(0)).bfloat16()  # bf16 expert outputs
    eye = torch.eye(4)
    with forward_precision("bf16", "cpu"):
        v = gram_schmidt(u)
        unguarded = gram_schmidt.__wrapped__(u)  # bf16 dot products and norms
    assert v.dtype == torch.float32
    assert (v @ v.transpose(1, 2) - eye).abs().max() < 1e-3
    assert (unguarded.float() @ unguarded.float().transpose(1, 2) - eye).abs().max() > 1e-3


def test_fp32_update_is_bit_identical_to_the_code_without_the_setting(learners, monkeypatch):
    """learner_precision fp32 enters no autocast, and the float32 regions change nothing there."""
    fp32, _ = learners
    batch = sac_batch(seed=2)
    with forward_precision("fp32", "cpu"):
        assert not torch.is_autocast_enabled("cpu")
    fwd_a, losses_a, grads_a = sac_step(fp32, batch)
    plain_gs = gram_schmidt.__wrapped__
    for module in (mixing, network):  # the modules that call it
        monkeypatch.setattr(module, "gram_schmidt", plain_gs)
    for owner, name in ((heads.MultiHead, "forward"), (fast_network, "forward_grouped"), (heads.SingleHead, "forward")):
        monkeypatch.setattr(owner, name, getattr(owner, name).__wrapped__)
    fwd_b, losses_b, grads_b = sac_step(fp32, batch)
    assert losses_a == losses_b
    for key, value in fwd_a.items():
        assert torch.equal(value, fwd_b[key]), key
    for name, grad in grads_a.items():
        assert torch.equal(grad, grads_b[name]), name


def test_bf16_mtppo_iteration_trains():
    """An MT3 MOORE iteration in bf16: finite losses, float32 weights (the full-batch critic step included)."""
    algo = (
        MTPPOConfig().environment("minigrid/MT3")
        .rl_module(model_config={"method": "moore", "num_experts": 2})
        .multitask(steps_per_task=64, minibatch_size_per_task=32, eval_episodes_per_task=1, learner_precision="bf16")
        .training(num_epochs=2).evaluation(evaluation_interval=None).debugging(seed=0)
    ).build_algo()
    try:
        result = algo.train()["learners"]
        for key in ("policy_loss", "vf_loss", "entropy"):
            assert np.isfinite(result[DEFAULT_MODULE_ID][key]), key
        assert result["__all_modules__"]["num_nonfinite_updates"] == 0
        module = algo.learner_group._learner.module[DEFAULT_MODULE_ID]
        assert all(p.dtype == torch.float32 for p in module.parameters())
    finally:
        algo.stop()


def test_rllib_report_tells_the_precisions_apart_by_what_the_learner_ran():
    from rllib_moore.analysis.results import Trial, method_label, method_labels, precision_ran

    model = {"model_config": {"method": "moore", "heads": "multi"}}
    assert method_label({**model, "learner_precision": "bf16"}) == "moore/multi+bf16"
    assert method_label({**model, "learner_precision": "fp32"}) == method_label(model) == "moore/multi"
    assert method_label({**model, "learner_precision": "auto"}) == "moore/multi+auto"  # not recorded
    auto = {**model, "learner_precision": "auto"}

    def trial(name: str, *ran: str | None) -> Trial:
        return Trial(Path(name), {**auto, "seed": len(name)}, [], [{"learner_precision": r} for r in ran])

    # auto is labelled by what its learner ran (provenance.json), so seeds on bf16 hardware and
    # seeds without it are never averaged together, and auto's fp32 seeds join explicit fp32's.
    on_amx, on_avx2, resumed_elsewhere, old = trial("a", "bf16"), trial("bb", "fp32"), trial("ccc", "bf16", "fp32"), trial("dddd")
    assert [precision_ran(t.provenance) for t in (on_amx, on_avx2, resumed_elsewhere, old)] == ["bf16", "fp32", None, None]
    labels = method_labels([on_amx, on_avx2, resumed_elsewhere, old])
    assert [labels[t.path] for t in (on_amx, on_avx2, resumed_elsewhere, old)] == [
        "moore/multi+bf16", "moore/multi", "moore/multi+auto", "moore/multi+auto"]


def test_compiled_mix_keeps_gram_schmidt_float32_under_bf16():
    """The learner's large batches run Gram-Schmidt inside the torch.compile'd mix: float32 there too."""
    gen = torch.Generator().manual_seed(0)
    u, w = torch.randn(300, 4, 400, generator=gen).bfloat16(), torch.randn(300, 4, generator=gen)
    with forward_precision("bf16", "cpu"):
        compiled = fast_mixing.CompiledMix(min_rows=1)(u, w, True)
        eager = mixing.mix_experts(u, w, True)
    assert compiled.dtype == eager.dtype == torch.float32
    assert torch.allclose(compiled, eager, atol=1e-5)
    with forward_precision("bf16", "cpu"):
        unguarded = torch.tanh((w.unsqueeze(-1) * gram_schmidt.__wrapped__(u)).sum(1))  # bf16 Gram-Schmidt
    assert (unguarded.float() - eager).abs().max() > 1e-3  # what float32 inside changes
