"""Asset factories, one module per stage; each builds its assets from the chosen profile."""
