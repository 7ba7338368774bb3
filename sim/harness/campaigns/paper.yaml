# The paper's Section 5.1.5 case exactly: fixed parameter errors, the default wind of docs/architecture.md; only the
# sensor noise differs between runs (each run's own seed).
description: the paper's Section 5.1.5 parameter errors, fixed; noise seeds vary
errors:
  b_T: -0.10
  b_m: -0.32
  m0: -0.10
  m: 0.034
  J: 0.33
wind:
  profile: default
  scale: 1.0
noise:
  seed: per-run
