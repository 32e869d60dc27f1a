"""Fly the autopilot's flight code against the plant in one process, without MAVLink.

The same data path as the two processes (state -> FlightController.step -> rotor
commands -> QuadModel), with the estimate taken straight from the model: for testing
flight logic and gains quickly. End-to-end behaviour over MAVLink is tested elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from autopilot.estimation.estimate import Estimate
from autopilot.flight import FlightController, FlightMode, FlightSettings
from autopilot.parameters import default_flight_settings
from quadcore.frames import DEFAULT_HOME
from quadcore.model.quadmodel import QuadModel
from quadcore.model.params import ModelOptions, VehicleParams


@dataclass
class Flight:
    model: QuadModel
    fc: FlightController
    period: float
    times: list = field(default_factory=list)
    track: list = field(default_factory=list)
    events: list = field(default_factory=list)

    def estimate(self) -> Estimate:
        s = self.model.snapshot()
        return Estimate(s.t, s.xi, s.xi_dot, s.xi_ddot, s.eta, s.nu)

    def run(self, seconds: float, until=None) -> None:
        n_sub = int(round(self.period / self.model.dt))
        for _ in range(int(round(seconds / self.period))):
            w = self.fc.step(self.estimate())
            self.events.extend(self.fc.drain_events())
            self.model.step(w, n_sub)
            self.times.append(self.model.t)
            self.track.append(self.model.xi.copy())
            if until is not None and until(self):
                return


def make_flight(plant: VehicleParams | None = None, settings: FlightSettings | None = None, period: float = 0.004) -> Flight:
    model = QuadModel(plant or VehicleParams(), ModelOptions(ground=True), dt=0.001)
    model.reset(w=np.zeros(4))
    fc = FlightController(settings or default_flight_settings())
    fc.set_home(DEFAULT_HOME)
    flight = Flight(model, fc, period)
    flight.run(0.1)
    return flight


__all__ = ["Flight", "make_flight", "FlightMode"]
