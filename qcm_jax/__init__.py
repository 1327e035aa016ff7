"""qcm_jax."""
