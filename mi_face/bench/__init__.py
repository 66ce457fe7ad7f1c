"""Benchmark harnesses a user reruns (`mi-face bench ...`): `real` measures the fit on real
photos, frames and photo sets (`bench.real`)."""
