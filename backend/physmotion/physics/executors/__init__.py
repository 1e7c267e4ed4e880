"""Where rollouts run: inline, local worker processes, Ray actors."""
