"""The benchmark suite: every task x policy x seed as a cached cell (:mod:`.cells`) and the
report in the paper's layout (:mod:`.report`); ``recipes/suite.py`` runs it."""
