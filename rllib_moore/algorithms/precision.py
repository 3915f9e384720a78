"""`learner_precision` for MTSAC's and MTPPO's learners: the update's network forward passes in
bf16 (torch.autocast), everything else in float32 (modules/precision.py says what stays float32)."""

from __future__ import annotations

import contextlib

from ray.rllib.core.learner.torch.torch_learner import TorchLearner
from ray.rllib.utils.annotations import override

from rllib_moore.modules.precision import forward_precision, full_precision, resolve_precision


class MixedPrecisionLearner:
    """TorchLearner addition: forward_train under `forward_precision()`, the losses and the backward
    pass with autocast off (their inputs, the heads' outputs, are float32). The parameters, their
    gradients and the optimiser state are float32 in both precisions; fp32 enters no autocast."""

    @override(TorchLearner)
    def build(self) -> None:
        super().build()
        # auto becomes bf16 or fp32 here, once, by this learner's device (modules/precision.py).
        self.precision = resolve_precision(self.config.learner_precision, self.device.type)

    def forward_precision(self) -> contextlib.AbstractContextManager:
        """The context of this learner's network forward passes (autocast bf16, or none for fp32)."""
        return forward_precision(self.precision, self.device.type)

    @override(TorchLearner)  # TorchLearner's private update body: the one place around forward_train and the losses
    def _uncompiled_update(self, batch, **kwargs):
        with self.forward_precision():  # RLlib's update: forward_train, losses, gradients, the step
            return super()._uncompiled_update(batch, **kwargs)

    @override(TorchLearner)
    def compute_losses(self, *, fwd_out, batch, **kwargs):
        with full_precision(self.device.type):
            return super().compute_losses(fwd_out=fwd_out, batch=batch, **kwargs)

    @override(TorchLearner)
    def compute_gradients(self, loss_per_module, **kwargs):
        with full_precision(self.device.type):
            return super().compute_gradients(loss_per_module, **kwargs)
