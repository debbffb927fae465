"""Many runs: Monte Carlo, Table 2, studies, their resumable store, statistics and task runners."""
