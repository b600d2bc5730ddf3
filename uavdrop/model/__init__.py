"""The model: frames and rotations, the dynamics of Eq. 1-8."""
