"""The physics stage: simulation, rollouts, objective, trajectory optimization, tracking controller."""
