"""Python transcription of the controller of Shen & Tsuchiya's tilt-rotor simulator.

Source: https://github.com/HansOersted/tiltrotor_simulator, commit
33ea257f5dc62da4dd75f9d9bee06c03b612ce82, file ``Quad_Tilt_Rotor_IdealModel.slx`` (a zip),
member ``simulink/stateflow/chart_301.xml``: the MATLAB function block "MATLAB Function2",
``function [walpha1, ..., domega1, ..., inverse_result, ToBeInversed, ...] = fcn(WRB, dWRB, m,
IB, L, Kf, Km, alpha1..4, omega1..4, dddpd, ddpd, dpd, pd, ddp, dp, p, Rd, ddwd, dwd, wd, dwB,
wB, ...)``. Parameters from ``parameters_setting_Ideal.m`` of the same commit (see NOTICE.md).

Only what the reference tests need is kept: the force and torque matrices ``F`` and ``tau``
(``barJalpha = [F; tau]``), their tilt derivative ``sigmapart``, the decoupling matrix
``ToBeInversed = JR [barJalpha sigmapart]``, the drift term ``ToBeMinused``, the attitude error
``eR`` and the ``pinv`` allocation. The matrices are copied entry by entry, in MATLAB's order
(MATLAB ``sin``/``cos`` -> numpy), nothing simplified.

The simulator's ``omega1..4`` are *signed* squared speeds omega|omega| (its
``parameters_setting_Ideal.m``: ``initial_omega1 = initial_angular_vel1 *
abs(initial_angular_vel1)`` with angular_vel 1, 3 < 0 and 2, 4 > 0); the inputs are ``domega``
(their rates, result(1:4)) and ``walpha`` (the tilt rates, result(5:8)).
"""

import numpy as np

__all__ = ["PARAMETERS", "F", "tau", "sigmapart", "to_be_inversed", "to_be_minused", "e_R",
           "allocate"]

#: parameters_setting_Ideal.m (IP1..IP4, the propeller inertias, are multiplied by 0 there)
PARAMETERS = {
    "m": 0.429,
    "L": 0.1785,
    "g": 9.8,
    "Kf": 8.048e-6,
    "Km": 2.423e-7,
    "IB": np.diag([2.237568e-3, 2.985236e-3, 4.80374e-3]),
    "initial_angular_vel": (-300.0, 300.0, -300.0, 300.0),
}


def F(alpha, Kf):
    """``F`` (3 x 4): body force per signed squared speed."""
    a1, a2, a3, a4 = alpha
    sin, cos = np.sin, np.cos
    return np.array([
        [0, Kf*sin(a2), 0, -Kf*sin(a4)],
        [Kf*sin(a1), 0, -Kf*sin(a3), 0],
        [-Kf*cos(a1), Kf*cos(a2), -Kf*cos(a3), Kf*cos(a4)],
    ])


def tau(alpha, L, Kf, Km):
    """``tau`` (3 x 4): body torque per signed squared speed."""
    a1, a2, a3, a4 = alpha
    sin, cos = np.sin, np.cos
    return np.array([
        [0, L*Kf*cos(a2)-Km*sin(a2), 0, -L*Kf*cos(a4)+Km*sin(a4)],
        [L*Kf*cos(a1)+Km*sin(a1), 0, -L*Kf*cos(a3)-Km*sin(a3), 0],
        [L*Kf*sin(a1)-Km*cos(a1), -L*Kf*sin(a2)-Km*cos(a2), L*Kf*sin(a3)-Km*cos(a3),
         -L*Kf*sin(a4)-Km*cos(a4)],
    ])


def sigmapart(alpha, omega, L, Kf, Km):
    """``sigmapart`` (6 x 4): d([F; tau] omega)/d alpha, i.e. [dF; dtau] * diag(omega)."""
    a1, a2, a3, a4 = alpha
    sin, cos = np.sin, np.cos
    M = np.array([
        [0, Kf*cos(a2), 0, -Kf*cos(a4)],
        [Kf*cos(a1), 0, -Kf*cos(a3), 0],
        [Kf*sin(a1), -Kf*sin(a2), Kf*sin(a3), -Kf*sin(a4)],
        [0, -L*Kf*sin(a2)-Km*cos(a2), 0, L*Kf*sin(a4)+Km*cos(a4)],
        [-L*Kf*sin(a1)+Km*cos(a1), 0, L*Kf*sin(a3)-Km*cos(a3), 0],
        [L*Kf*cos(a1)+Km*sin(a1), -L*Kf*cos(a2)+Km*sin(a2), L*Kf*cos(a3)+Km*sin(a3),
         -L*Kf*cos(a4)+Km*sin(a4)],
    ])
    return M @ np.diag(omega)


def to_be_inversed(WRB, m, IB, L, Kf, Km, alpha, omega):
    """``ToBeInversed = JR * [barJalpha sigmapart]`` (6 x 8), columns (domega1..4, walpha1..4)."""
    JR = np.block([[1 / m * WRB, np.zeros((3, 3))], [np.zeros((3, 3)), np.linalg.inv(IB)]])
    barJalpha = np.vstack([F(alpha, Kf), tau(alpha, L, Kf, Km)])
    return JR @ np.hstack([barJalpha, sigmapart(alpha, omega, L, Kf, Km)])


def to_be_minused(dWRB, m, Kf, alpha, omega):
    """``ToBeMinused = [1/m * dWRB * F * omega; 0; 0; 0]``: no gyroscopic term in rows 4-6."""
    return np.concatenate([1 / m * dWRB @ F(alpha, Kf) @ np.asarray(omega), np.zeros(3)])


def e_R(WRB, Rd):
    """``eR = 1/2 * vee(WRB.' * Rd - Rd.' * WRB)``."""
    M = WRB.T @ Rd - Rd.T @ WRB
    return 0.5 * np.array([M[2, 1], M[0, 2], M[1, 0]])


def allocate(WRB, dWRB, m, IB, L, Kf, Km, alpha, omega, dddpr, ddwBr):
    """``result = pinv(ToBeInversed) * ([dddpr; ddwBr] - ToBeMinused)``: (domega, walpha).

    ``dddpr``/``ddwBr`` are the outer loops' commands (the simulator builds them with its own
    gains kp1..3, kw1..3; the caller passes them in)."""
    B = to_be_inversed(WRB, m, IB, L, Kf, Km, alpha, omega)
    return np.linalg.pinv(B) @ (np.concatenate([dddpr, ddwBr]) - to_be_minused(dWRB, m, Kf,
                                                                                alpha, omega))
