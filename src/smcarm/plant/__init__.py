"""The true world: friction, disturbances, model error; MuJoCo as the plant."""
