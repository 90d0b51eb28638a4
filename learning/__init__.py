"""Deep-RL trajectory tracking: the ``SSMRTracking-v0`` environment and its training tools.

The package is laid out by job:

- ``env/``: the environment (single and vector), observations, reward, randomization;
- ``algos/``: the agent table and how each agent is built (MLP, LSTM, privileged critic);
- ``training/``: the training loop, run folders, evaluation, curves, sweeps, tuning;
- ``deploy/``: the learned controller, checkpoint integrity, ONNX export and runtime;
- ``config.py``: the run configuration shared by all of them.

The modules at the top (``train``, ``export``, ``tune``, ``sweep``, ``curves``,
``evaluation``, ``integrity``) are the commands, ``python -m learning.<command>``.

Importing this package registers ``SSMRTracking-v0`` with Gymnasium (lazily: the entry
point is a string, so neither torch nor stable-baselines3 is imported here)::

    import gymnasium, learning
    env = gymnasium.make("SSMRTracking-v0")            # default EnvConfig
    env = gymnasium.make("SSMRTracking-v0", config=my_env_config)
    envs = gymnasium.make_vec(                         # N robots on one batched plant
        "SSMRTracking-v0", num_envs=64, vectorization_mode="vector_entry_point"
    )
"""

import importlib
import importlib.abc
import importlib.util
import sys

import gymnasium

ENV_ID = "SSMRTracking-v0"

#: Module paths that checkpoints trained before the package was laid out by job pickled
#: (the recurrent agents' policy and replay classes, the privileged critic's policy), and
#: where those modules live now. Unpickling such a checkpoint imports the old name, which
#: resolves to the new module.
MOVED_MODULES = {
    "learning.recurrent": "learning.algos.recurrent",
    "learning.privileged": "learning.algos.privileged",
}


def current_module_name(name: str) -> str | None:
    """The module a moved name now lives at, or None if ``name`` did not move."""
    for old, new in MOVED_MODULES.items():
        if name == old or name.startswith(old + "."):
            return new + name[len(old) :]
    return None


class _MovedModuleFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Import an old module path (:data:`MOVED_MODULES`) as the module it moved to."""

    def find_spec(self, fullname, path=None, target=None):
        if current_module_name(fullname) is None:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec):
        return importlib.import_module(current_module_name(spec.name))

    def exec_module(self, module):
        """The module was executed under its new name; nothing to run again."""


if not any(isinstance(finder, _MovedModuleFinder) for finder in sys.meta_path):
    sys.meta_path.insert(0, _MovedModuleFinder())

if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point="learning.env.single:SSMRTrackingEnv",
        vector_entry_point="learning.env.vector:SSMRTrackingVectorEnv",
    )
