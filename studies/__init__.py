"""studies: the closed-loop runner, the paper's studies, report plots and the ``plantsim`` CLI."""
