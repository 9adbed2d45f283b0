"""Many runs at once: the loss sweep on process swarms, Monte Carlo on the engine."""
