"""Small matrices as configuration values: nested tuples, hashable, so that a config
holding one stays a valid ``jax.jit`` static argument."""

Matrix2 = tuple[tuple[float, float], tuple[float, float]]
Matrix3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]
