"""The least actuator force that gives the tool point a wanted acceleration (theta left free),
as a CasADi NLP solved by IPOPT with the model's differentiable functions (``model.casadi``).

Run: ``.venv/bin/python examples/python/min_force_nlp.py``; tests/test_nlp_example.py runs it
and checks the result against the closed-form (KKT) solution.
"""
import casadi
import numpy as np

import vgt_sym

model = vgt_sym.load()
q, qd = np.array([0.25, 0.25, 0.37]), np.array([0.1, -0.2, 0.05])  # state [m, m/s]
xdd_task = np.array([0.5, -0.3])  # wanted acceleration of the tool point (x, y) [m/s^2]
qdd = casadi.SX.sym("qdd", 3)  # decision: stroke accelerations [m/s^2]
F = model.casadi("vgt_inverse_dynamics")(q, qd, qdd)  # Eq. 18: F = M qdd + C [N]
xdd = model.casadi("vgt_jacobian")(q) @ qdd + model.casadi("vgt_task_acc_bias")(q, qd)
solver = casadi.nlpsol("min_force", "ipopt", {"x": qdd, "f": casadi.sumsqr(F), "g": xdd[:2]})
sol = solver(x0=np.zeros(3), lbg=xdd_task, ubg=xdd_task)  # equality: xdd[:2] = xdd_task
qdd_opt = sol["x"].full().ravel()
F_opt = model.inverse_dynamics(q, qd, qdd_opt)  # [N]
print(solver.stats()["return_status"], "F =", F_opt, "N, qdd =", qdd_opt, "m/s^2")
