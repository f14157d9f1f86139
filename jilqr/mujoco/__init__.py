"""MuJoCo models for jilqr (placeholder of the rigid branch; replaced at merge)."""
