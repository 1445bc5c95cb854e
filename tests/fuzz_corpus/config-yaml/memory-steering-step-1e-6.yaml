planner:
  hypotheses:
    steering_step_deg: 0.000001
