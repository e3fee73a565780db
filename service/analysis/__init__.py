"""Analysis of finished and running work: a study's results with interval estimates (numpy/scipy, no database)."""
