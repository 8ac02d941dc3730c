"""bee-sitl: the bee side of the stack (camera, env, policy, onboard client, recorder, analysis).

Importing the package registers ``BeeTunnel-v0`` with Gymnasium; heavy pieces (torch, zenoh,
shap) load only in the modules that need them.
"""

import gymnasium as _gym

__version__ = "0.1.0"

# The env truncates at the paper's 30 s itself, so no TimeLimit wrapper is added.
_gym.register(id="BeeTunnel-v0", entry_point="bee_sitl.env:BeeTunnelEnv")
