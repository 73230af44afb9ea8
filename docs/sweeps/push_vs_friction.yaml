# Push robustness over the ground's friction coefficient and the push's force (docs/sweeps.md).
# A 0.5 m/s trot with the default (robust) planner, pushed sideways (+y) for 0.1 s at t = 2 s, two seeds per cell.
base:
  duration_s: 4.0
  command: [0.5, 0.0, 0.0]
  push: {time_s: 2.0, duration_s: 0.1}
grid:
  friction: [0.1, 0.2, 0.4, 0.8]
  push.force_n: [100, 200, 300, 400, 500]
runs: [{seed: 0}, {seed: 1}]   # each cell twice: the heat map shows the share that fell
heatmap: {metric: fell}
