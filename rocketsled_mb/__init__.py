"""rocketsled_mb: rigid-flexible multibody simulation of rocket-propelled sleds on MuJoCo."""
