"""The config of the pendulum user model (tests/example_user_model.py), shared by the config and export tests.

A module of its own: taking it from example_user_model.py would import that
module (into sys.modules) before the loader tests that must find it by path.
"""

#: ``kind`` is left to fill in (``.format(kind=...)``): the tests load the model under fresh module names.
PENDULUM_CONFIG = """
[model]
kind = "{kind}"
mass = 2.0
length = 0.5
damping = 0.05

[output]
measured = ["theta"]

[trajectory]
objective = "time"
x_initial = [0.0, 0.0]
x_final = [1.0, 0.0]
u_max = [5.0]
segments = 10

[noise]
Sigma0 = [1e-4, 1e-4]
Xi = [0.0, 1e-2]
Theta = [1e-4]

[cost]
Q0 = [1.0, 0.1]
R0 = [0.1]
F0 = [10.0, 1.0]
"""


def pendulum_toml(kind: str = "example_user_model:pendulum", simulation: str = "") -> str:
    """The pendulum config with ``kind``, and a ``[simulation]`` table of ``simulation``'s lines if given."""
    text = PENDULUM_CONFIG.format(kind=kind)
    return text + (f"\n[simulation]\n{simulation.strip()}\n" if simulation else "")
