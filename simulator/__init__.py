"""The helicopter plant: eq. (1)-(3) of Ren et al. as a pure, compiled step function.

dynamics (the stochastic 6-DOF model and its Euler-Maruyama step), disturbances (d1, d2,
G_V, G_mu of Section 5), params (true-plant parameters). The simulator process (heli-sim)
is a thin shell around ``dynamics.step``.
"""
