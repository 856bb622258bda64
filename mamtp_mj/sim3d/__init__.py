"""The task flown in MuJoCo: scene, sensors, estimator, command chain, quadrotor dynamics, Pursuit3D."""
