"""retd3_jax: RE-TD3 gait learning for the Laikago quadruped in JAX + MuJoCo MJX."""

__version__ = "0.1.0"
