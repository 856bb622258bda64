"""The batched 2D model of the task (``[B, ...]`` arrays): the paper's kinematics."""
