"""The paper's quadcopter model: Table 1 parameters, equations, dynamics, RK4 and the stepping model."""
