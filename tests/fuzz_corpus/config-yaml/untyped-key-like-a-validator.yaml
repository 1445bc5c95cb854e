planner:
  hypo: 1
sensor[:
  x: {kind: t}
