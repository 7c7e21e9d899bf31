"""What a run means: the Result, its status, limits, accuracy and metrics."""
