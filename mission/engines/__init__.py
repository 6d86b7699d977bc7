"""In-process engines: batch (the same cores wired in memory) and the vectorized fleet engine."""
