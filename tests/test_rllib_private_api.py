"""Every private Ray name rllib_moore relies on, in one table, checked against the installed Ray, and
the table checked against the package (a rescan), so a Ray upgrade fails here with a clear message
rather than deep in a run. Also: building the modules logs no RLModule(config=...) deprecation warning."""

from __future__ import annotations

import ast
import importlib
import inspect
import logging
import pathlib
import re
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import ray
from ray._common.deprecation import deprecation_warning
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.util.debug import reset_log_once

import rllib_moore
from rllib_moore.modules.ppo_module import MoorePPOTorchRLModule
from rllib_moore.modules.sac_module import MooreSACTorchRLModule

PACKAGE = pathlib.Path(rllib_moore.__file__).parent
ENV_RUNNER = "ray.rllib.env.single_agent_env_runner.SingleAgentEnvRunner"
LEARNER = "ray.rllib.core.learner.learner.Learner"
TORCH_LEARNER = "ray.rllib.core.learner.torch.torch_learner.TorchLearner"
CONFIG = "ray.rllib.algorithms.algorithm_config.AlgorithmConfig"
RL_MODULE = "ray.rllib.core.rl_module.rl_module.RLModule"
CHECKPOINTABLE = "ray.rllib.utils.checkpoints.Checkpointable"

# (Ray class or module, private name, the parameter names we rely on (a method) or None (an attribute),
# where rllib_moore uses it). The one list of them: test_the_table_lists_every_private_ray_name rescans.
PRIVATE_NAMES = [
    (RL_MODULE, "_forward", ("batch", "kwargs"), "modules/ppo_module.py, modules/sac_module.py"),
    (RL_MODULE, "_forward_train", ("batch", "kwargs"), "modules/sac_module.py"),
    (RL_MODULE, "_forward_exploration", ("batch", "kwargs"), "modules/action_sampling.py"),
    (ENV_RUNNER, "_sample", ("num_timesteps", "num_episodes", "explore", "random_actions", "force_reset"),
     "algorithms/env_runner.py"),
    (ENV_RUNNER, "_new_episode", ("env_index", "episodes"), "algorithms/env_runner.py"),
    (ENV_RUNNER, "_make_on_episode_callback", ("which", "idx", "episodes"), "algorithms/env_runner.py"),
    (ENV_RUNNER, "_increase_sampled_metrics", ("num_steps", "num_episodes_completed"), "algorithms/env_runner.py"),
    (ENV_RUNNER, "_ongoing_episodes", None, "algorithms/env_runner.py"),
    (ENV_RUNNER, "_ongoing_episodes_for_metrics", None, "algorithms/env_runner.py"),
    (ENV_RUNNER, "_done_episodes_for_metrics", None, "algorithms/env_runner.py"),
    (ENV_RUNNER, "_needs_initial_reset", None, "algorithms/env_runner.py"),
    (ENV_RUNNER, "_seed", None, "algorithms/env_runner.py"),
    (ENV_RUNNER, "_device", None, "algorithms/env_runner.py"),
    (ENV_RUNNER, "_weights_seq_no", None, "algorithms/env_runner.py"),
    (CHECKPOINTABLE, "_check_component", ("name", "components", "not_components"),
     "algorithms/env_runner.py, algorithms/mtppo/learner.py, algorithms/run_state.py"),
    (TORCH_LEARNER, "_make_modules_ddp_if_necessary", (), "algorithms/mtppo/learner.py"),
    (TORCH_LEARNER, "_uncompiled_update", ("batch", "kwargs"), "algorithms/precision.py"),
    (TORCH_LEARNER, "_set_optimizer_state", ("state",), "algorithms/guards.py"),
    (LEARNER, "_make_batch_if_necessary", ("training_data",), "algorithms/mtppo/learner.py"),
    (LEARNER, "_create_iterator_if_necessary", ("training_data", "num_total_minibatches", "num_epochs",
                                                "minibatch_size", "shuffle_batch_per_epoch", "kwargs"),
     "algorithms/mtppo/learner.py"),
    (LEARNER, "_optimizer_parameters", None, "algorithms/guards.py, algorithms/mtppo/learner.py"),
    (LEARNER, "_params", None, "algorithms/mtppo/learner.py"),
    (LEARNER, "_learner_connector", None, "algorithms/mtppo/learner.py"),
    ("ray.rllib.utils.minibatch_utils.MiniBatchCyclicIterator", "_batch", None, "algorithms/mtppo/learner.py"),
    ("ray.rllib.utils.minibatch_utils.MiniBatchDummyIterator", "_batch", None, "algorithms/mtppo/learner.py"),
    ("ray.rllib.algorithms.algorithm.Algorithm", "_run_one_training_iteration_and_evaluation_in_parallel", (),
     "algorithms/evaluation.py"),
    ("ray.tune.trainable.trainable.Trainable", "_storage", None, "algorithms/callbacks.py"),
    (CONFIG, "_model_config", None, "algorithms/checks.py"),
    (CONFIG, "_model_config_auto_includes", None, "algorithms/mtsac.py"),
    (CONFIG, "_translate_special_keys", ("key", "warn_deprecated"), "algorithms/checks.py"),
    ("ray._common.deprecation", "DEPRECATED_VALUE", None, "algorithms/checks.py"),
    ("ray._common.deprecation", "logger", None, "modules/rllib_warnings.py (its name, DEPRECATION_LOGGER)"),
]
RAY_PRIVATE_MODULE = re.compile(r"ray(\.\w+)*\._")  # a private module on a Ray import path: ray._common
NOT_RAY_ROOTS = {"torch", "np", "numpy"}  # torch._dynamo, np._core, ...: torch's and numpy's, not Ray's
NOT_RAY_NAMES = {"_version"}  # a torch tensor's in-place version counter (modules/fast/numpy_network.py), not Ray's


def resolve(owner: str):
    """The Ray module or class named `owner` (a dotted path)."""
    try:
        return importlib.import_module(owner)
    except ModuleNotFoundError:
        module, _, name = owner.rpartition(".")
        return getattr(importlib.import_module(module), name)


def assigned_names(cls: type) -> set[str]:
    """The `self._x` attributes that `cls` or a class above it assigns, and the `_x` it defines."""
    names = set()
    for klass in cls.__mro__:
        names |= {n for n in vars(klass) if n.startswith("_")}
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        except (OSError, TypeError):
            continue
        for node in ast.walk(tree):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
                node, (ast.AnnAssign, ast.AugAssign)) else []
            names |= {t.attr for t in targets if isinstance(t, ast.Attribute) and isinstance(t.value, ast.Name)
                      and t.value.id == "self" and t.attr.startswith("_")}
    return names


# The parameter Ray's tracing adds to an actor class's methods once a process has made it an actor
# (as another test of the same pytest worker may have): not part of the signature we rely on.
RAY_TRACING_PARAMETER = "_ray_trace_ctx"


def missing_or_changed(owner: str, name: str, params: tuple[str, ...] | None) -> str | None:
    """What changed about Ray's `owner`.`name`, or None if it is as the table says."""
    try:
        target = resolve(owner)
    except (ImportError, AttributeError):
        return f"{owner} no longer exists"
    if inspect.ismodule(target):
        return None if hasattr(target, name) else "it no longer exists"
    if name not in assigned_names(target):
        return "it no longer exists"
    if params is None:
        return None
    attr = inspect.getattr_static(target, name)
    bound = not isinstance(attr, staticmethod)  # a method's or classmethod's first parameter: self or cls
    found = tuple(inspect.signature(getattr(attr, "__func__", attr)).parameters)[bound:]
    found = tuple(p for p in found if p != RAY_TRACING_PARAMETER)
    return None if found == params else f"its parameters are {found}, not {params}"


def test_every_private_ray_name_still_exists_with_its_signature():
    """A private Ray name that is gone or whose parameters changed fails with one line each."""
    problems = [
        f"Ray {ray.__version__} changed RLlib's private {owner.rpartition('.')[2]}.{name} that rllib_moore "
        f"relies on at {where}; {problem}"
        for owner, name, params, where in PRIVATE_NAMES
        if (problem := missing_or_changed(owner, name, params)) is not None
    ]
    assert not problems, "\n".join(problems)


def package_classes() -> list[type]:
    """Every class defined in rllib_moore."""
    classes = []
    for path in sorted(PACKAGE.rglob("*.py")):
        name = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
        module = importlib.import_module(name)
        classes += [obj for obj in vars(module).values() if inspect.isclass(obj) and obj.__module__ == name]
    return classes


def ray_private_names() -> set[str]:
    """The private names the Ray classes above rllib_moore's classes (and the table's) define or assign."""
    ray_classes = {klass for cls in package_classes() for klass in cls.__mro__ if klass.__module__.startswith("ray.")}
    ray_classes |= {target for owner, *_ in PRIVATE_NAMES if inspect.isclass(target := resolve(owner))}
    names = set().union(*(assigned_names(cls) for cls in ray_classes))
    return {n for n in names if not n.startswith("__") and n != "_abc_impl"}


def private_uses(source: str) -> set[tuple[str, str | None]]:
    """(name, class) of the private names a source reads (class None), defines in a class or imports
    from a private Ray module ('ray._common.deprecation.DEPRECATED_VALUE'); torch's and numpy's
    own (torch._dynamo) left out."""
    used, in_class = set(), {}
    tree = ast.parse(source)
    for cls in (n for n in ast.walk(tree) if isinstance(n, ast.ClassDef)):  # self._x and super()._x: that class's
        in_class |= {id(n): cls.name for n in ast.walk(cls) if isinstance(n, ast.Attribute) and (
            isinstance(n.value, ast.Name) and n.value.id == "self" or isinstance(n.value, ast.Call)
            and isinstance(n.value.func, ast.Name) and n.value.func.id == "super")}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and id(node) in in_class and node.attr.startswith("_") \
                and not node.attr.startswith("__"):
            used.add((node.attr, in_class[id(node)]))
        elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            root = node.value
            while isinstance(root, ast.Attribute):
                root = root.value
            if not (isinstance(root, ast.Name) and root.id in NOT_RAY_ROOTS):
                used.add((node.attr, None))
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in ("getattr", "hasattr")
              and len(node.args) > 1 and isinstance(node.args[1], ast.Constant)):
            used.add((str(node.args[1].value), None))
        elif isinstance(node, ast.ClassDef):
            used |= {(f.name, node.name) for f in node.body if isinstance(f, ast.FunctionDef)
                     and f.name.startswith("_") and not f.name.startswith("__")}
        elif isinstance(node, ast.ImportFrom) and RAY_PRIVATE_MODULE.match(node.module or ""):
            used |= {(f"{node.module}.{alias.name}", None) for alias in node.names}
    return used


def ray_names_above(file: str, class_name: str) -> set[str] | None:
    """The private names of the Ray classes above the package's class `class_name` of `file` (None: none above it)."""
    module = "rllib_moore." + file.removesuffix(".py").replace("/", ".")
    try:
        cls = getattr(importlib.import_module(module), class_name)
    except (ImportError, AttributeError):
        return None
    ray_classes = [klass for klass in cls.__mro__ if klass.__module__.startswith("ray.")]
    return set().union(*map(assigned_names, ray_classes)) if ray_classes else None  # a mixin: any Ray class's


def unlisted_private_names(sources: dict[str, str]) -> list[str]:
    """'file: name' for every private Ray name in the sources (a package path: its source) that PRIVATE_NAMES lacks."""
    listed = {name for _, name, *_ in PRIVATE_NAMES} | {f"{owner}.{name}" for owner, name, *_ in PRIVATE_NAMES}
    ray_names = ray_private_names()
    unlisted = set()
    for file, source in sources.items():
        for name, class_name in private_uses(source):
            above = None if class_name is None else ray_names_above(file, class_name)
            if name not in listed | NOT_RAY_NAMES and (name.startswith("ray.") or name in (ray_names if above is None else above)):
                unlisted.add(f"{file}: {name}")
    return sorted(unlisted)


def package_sources() -> dict[str, str]:
    """{path in the package: source} of every module of rllib_moore."""
    return {str(path.relative_to(PACKAGE)): path.read_text() for path in sorted(PACKAGE.rglob("*.py"))}


def test_the_table_lists_every_private_ray_name():
    """A private Ray name the package uses (an override, a read, a private module's import) is in PRIVATE_NAMES."""
    unlisted = unlisted_private_names(package_sources())
    assert not unlisted, ("rllib_moore uses private Ray names that tests/test_rllib_private_api.py's PRIVATE_NAMES "
                          "lacks (add each, with a comment at the use saying why):\n" + "\n".join(unlisted))


def test_the_rescan_finds_an_unlisted_private_name():
    """The rescan sees a new private read, a new private override and a private module's import."""
    source = ("from ray._common.usage import usage_lib\n"
              "class Runner:\n    def _try_env_reset(self):\n        return self.algo._remote_worker_ids_for_metrics()\n")
    assert unlisted_private_names({"x.py": source}) == [
        "x.py: _remote_worker_ids_for_metrics", "x.py: _try_env_reset", "x.py: ray._common.usage.usage_lib"]


class Records(logging.Handler):
    """The messages of the records it handles."""

    def __init__(self):
        super().__init__()
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


@pytest.fixture
def ray_log():
    """The messages Ray's loggers log while the test runs (Ray's logger does not propagate to caplog's)."""
    records, logger = Records(), logging.getLogger("ray")
    level = logger.level  # `rllib` (cli.main, run in-process by other tests) sets ERROR
    logger.setLevel(logging.INFO)
    logger.addHandler(records)
    yield records.messages
    logger.removeHandler(records)
    logger.setLevel(level)


def test_building_the_modules_logs_no_rl_module_config_deprecation(ray_log):
    """RLlib warns of RLModuleConfig once per process (log_once); reset, the PPO and SAC modules (RLlib's
    MultiRLModule around them too) build without it, and other deprecation warnings still reach the log."""
    space = gym.spaces.Dict({"obs": gym.spaces.Box(-np.inf, np.inf, (39,), np.float32), "task_id": gym.spaces.Discrete(3)})
    for module_class, action_space in ((MoorePPOTorchRLModule, gym.spaces.Discrete(7)),
                                       (MooreSACTorchRLModule, gym.spaces.Box(-1.0, 1.0, (4,), np.float32))):
        reset_log_once()
        spec = RLModuleSpec(module_class=module_class, observation_space=space, action_space=action_space)
        spec.build()
        MultiRLModuleSpec(rl_module_specs={"default_policy": spec}).build()
    deprecation_warning(old="test_rllib_private_api's own deprecated thing")
    assert not [m for m in ray_log if "RLModuleConfig" in m], ray_log
    assert any("test_rllib_private_api's own deprecated thing" in m for m in ray_log), ray_log
