"""DBC scalings: quantisation of x1..x4, ms, mu and force costs < 1 % of RMS body acceleration.

Closed loop with the paper's K_s (eq. 37) on an ISO 8608 class C road (Gq(n0) = 256e-6 m^3,
physical scaling) at 35 km/h, with ms(t) = 973 + 100 sin t, mu(t) = 114 + 10 cos t and a 5 ms
actuator delay. The controller samples at 1 kHz; in the quantised run every value it uses
passes through the real encode/decode of can_db.
"""

from __future__ import annotations

import math

import numpy as np

from can_db import Corner, ForceCommand, MassFrame, Mode, StateFrame, decode, encode
from plant_emulator.roads import ISO_GRADES, iso_road_velocity
from qcar_model import paper_vehicle
from qcar_model.vertices import plant_matrices

K_S = 1e4 * np.array([-3.3260, 5.6998, -2.5167, 0.2824])
DT = 1e-3
DELAY_STEPS = 5


def wire(value: StateFrame | MassFrame | ForceCommand) -> StateFrame | MassFrame | ForceCommand:
    fid, payload = encode(value, Corner.FL, 0)
    out = decode(fid, payload)[2]
    assert isinstance(out, (StateFrame, MassFrame, ForceCommand))
    return out


def simulate(quantise: bool, seconds: float = 20.0, seed: int = 3) -> float:
    v = paper_vehicle()
    n = int(seconds / DT)
    w = iso_road_velocity(ISO_GRADES["C"], 35 / 3.6, DT, n, seed)
    x = np.zeros(4)
    queue = [0.0] * DELAY_STEPS
    acc = np.empty(n)
    for k in range(n):
        t = k * DT
        ms, mu = 973 + 100 * math.sin(t), 114 + 10 * math.cos(t)
        xs = x
        if quantise:
            st = wire(StateFrame(*x))
            assert isinstance(st, StateFrame)
            xs = np.array([st.x1, st.x2, st.x3, st.x4])
            wire(MassFrame(ms, mu))  # K_s is the same in every rule: masses only pass through
        u = float(K_S @ xs)
        if quantise:
            cmd = wire(ForceCommand(u, Mode.ACTIVE, 0))
            assert isinstance(cmd, ForceCommand)
            u = cmd.force
        queue.append(u)
        ua = queue.pop(0)
        p = plant_matrices(v, ms, mu)

        drive = p.B[:, 0] * ua + p.B1[:, 0] * w[k]

        def f(xx: np.ndarray, A: np.ndarray = p.A, drive: np.ndarray = drive) -> np.ndarray:
            return A @ xx + drive

        k1 = f(x)
        k2 = f(x + DT / 2 * k1)
        k3 = f(x + DT / 2 * k2)
        k4 = f(x + DT * k3)
        acc[k] = float(p.C1[0] @ x + p.D1[0, 0] * ua)
        x = x + DT / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    tail = acc[int(1.0 / DT):]
    return float(np.sqrt(np.mean(tail**2)))


def test_quantisation_costs_under_one_percent_of_rms_body_acceleration() -> None:
    exact = simulate(quantise=False)
    quant = simulate(quantise=True)
    change = abs(quant - exact) / exact
    print(f"RMS body acceleration: exact {exact:.5f} m/s^2, quantised {quant:.5f} m/s^2, change {change:.4%}")
    assert exact > 0.05  # a class C road at 35 km/h really shakes the body
    assert change < 0.01
