"""bee-sitl: the bee side of the stack (camera, env, policy, onboard client, recorder, analysis).

Kept light on import: heavy pieces (torch, zenoh, shap) load only in the modules that need them.
"""

__version__ = "0.1.0"
