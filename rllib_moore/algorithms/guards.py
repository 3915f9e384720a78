"""Non-finite updates never reach the weights: skipped, counted, and a run of them stops training."""

from __future__ import annotations

import logging

import torch
from ray.rllib.core import ALL_MODULES

logger = logging.getLogger(__name__)
NUM_NONFINITE_UPDATES = "num_nonfinite_updates"


class NonFiniteUpdateGuard:
    """TorchLearner mixin: a minibatch whose loss or gradient is not finite changes neither the
    weights nor the Adam state.

    Without a host sync: the check stays a device tensor and reaches the (fused) Adam
    optimisers as `found_inf`, as torch.amp's GradScaler passes it, and they skip the step.
    The count is in the results at learners/__all_modules__/num_nonfinite_updates; once per
    learner update (a training iteration), a run of `config.max_consecutive_nonfinite_updates`
    skipped minibatches in a row raises (0: never).
    """

    def _guard_gradients(self, loss_per_module: dict, grads: dict) -> dict:
        """Marks this step for skipping on the optimisers if any loss or gradient is inf/NaN."""
        norms = [loss.detach().sum() for loss in loss_per_module.values()]
        if grads:
            norms.append(torch.nn.utils.get_total_norm(list(grads.values())))  # inf/NaN if any entry is
        nonfinite = ~torch.isfinite(torch.stack(norms)).all()  # [] bool, on the device
        found_inf = nonfinite.float()
        for optim in self._optimizer_parameters:  # Learner's private optimiser list (no public one of all)
            optim.found_inf = found_inf  # fused Adam skips the step (weights, moments and count)
        if not hasattr(self, "_nonfinite_run"):
            self._nonfinite_run = self._longest_nonfinite_run = torch.zeros((), dtype=torch.long, device=nonfinite.device)
        self._nonfinite_run = torch.where(nonfinite, self._nonfinite_run + 1, 0)  # skipped minibatches in a row
        self._longest_nonfinite_run = torch.maximum(self._longest_nonfinite_run, self._nonfinite_run)  # this update's
        self.metrics.log_value((ALL_MODULES, NUM_NONFINITE_UPDATES), found_inf, reduce="lifetime_sum")
        return grads

    # Learner's private hook of set_state for the optimisers (no public one).
    def _set_optimizer_state(self, state: dict) -> None:
        """Restores the optimisers as fused Adam, whatever the checkpoint says.

        An optimiser's state dict carries its param groups' options, `fused` among them; a
        checkpoint written with non-fused Adam (before the guard used found_inf) would otherwise
        turn the optimisers back into an Adam that rejects found_inf.
        """
        for opt in state.values():
            for group in opt["state"].get("param_groups", []):
                group.update(fused=True, foreach=False)
        super()._set_optimizer_state(state)

    def after_gradient_based_update(self, *, timesteps) -> None:
        super().after_gradient_based_update(timesteps=timesteps)
        self._check_nonfinite_run()

    def _check_nonfinite_run(self) -> None:
        """Once per update call (one host sync): warns of skipped minibatches, raises on too many in a row."""
        if not hasattr(self, "_nonfinite_run"):
            return
        # The next update's longest run starts with the run this one ends in.
        longest, self._longest_nonfinite_run = int(self._longest_nonfinite_run), self._nonfinite_run
        if not longest:
            return
        logger.warning("skipped updates with a non-finite loss or gradient (%d in a row)", longest)
        limit = self.config.max_consecutive_nonfinite_updates
        if limit and longest >= limit:
            raise RuntimeError(
                f"{longest} updates in a row had a non-finite loss or gradient; "
                f"stopped before NaN reaches the weights. Check the rewards and observations for "
                f"NaN/inf or lower the learning rate (max_consecutive_nonfinite_updates={limit})"
            )
