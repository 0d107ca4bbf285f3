"""What a finished run says: metrics (:mod:`vampc.analysis.metrics`) and the paper's figures
(:mod:`vampc.analysis.plots`)."""
