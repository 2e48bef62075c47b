"""The controller's buffer layout: where each reference and each logged signal sits in its arrays.

Plain integers, no code: the autopilot's controller and PID law fill these buffers, and the in-process
loop, the online metrics and the log writer read them. It lives in the core (not in
``autopilot.laws.controller``) so that those readers need not import the controller, and the PID law can
share the layout without importing the controller that calls it.

``refs`` (REF_SIZE): the references at time t. ``out`` (OUT_SIZE): every internal signal for the log, in
the field order of HELI_CTRL_POS (POS_FIELDS, then the thrust) then HELI_CTRL_ATT (ATT_FIELDS), three
values (x, y, z or phi, theta, psi) per field.

Compiled code (njit) reads these as constants: a file that names njit is part of the compile cache's
source stamp (:func:`helisitl.core.jit._source_stamp`), so an edited offset recompiles its readers.
"""

# references at time t
REF_POS_D = 0  # X_d, Y_d, Z_d
REF_PSI_D = 3
REF_LOW = 4  # X, Y, Z, phi, theta, psi lower bounds
REF_UP = 10
REF_SIZE = 16

POS_FIELDS = ("pos_d", "pos_c", "pos_r", "bound_low", "bound_up", "z1", "e1", "z2", "e2",
              "rho1", "d1_hat", "fls1", "alpha1", "force")  # fmt: skip
ATT_FIELDS = ("att_d", "att_c", "att_r", "bound_low", "bound_up", "z3", "e3", "z4", "e4",
              "rho3", "d2_hat", "fls2", "alpha2", "mu_c", "torque")  # fmt: skip
O_POS_D, O_POS_C, O_POS_R, O_PLOW, O_PUP, O_Z1, O_E1, O_Z2, O_E2 = range(0, 27, 3)
O_RHO1, O_D1, O_FLS1, O_ALPHA1, O_FORCE = range(27, 42, 3)
O_THRUST = 42
O_ATT_D, O_ATT_C, O_ATT_R, O_ALOW, O_AUP, O_Z3, O_E3, O_Z4, O_E4 = range(43, 70, 3)
O_RHO3, O_D2, O_FLS2, O_ALPHA2, O_MU_C, O_TORQUE = range(70, 88, 3)
POS_SIZE = 43
OUT_SIZE = 88
