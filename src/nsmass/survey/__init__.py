"""Finding lenses and planning observations (Tian & Mao 2012, Sect. 4): pulsar and galaxy
catalogues, cross-matching with proper motions, lensing probability, exposure times."""
