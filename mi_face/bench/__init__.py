"""Benchmark harnesses a user reruns (`mi-face bench ...`): `synthetic` scores the fit on
path-traced faces of known shape (`bench fit`), `real` on real photos, frames and photo sets
(`bench real`)."""
