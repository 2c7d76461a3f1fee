"""From observations to a posterior: one experiment's forward model (`experiments`),
priors and noise models, the inference options (`methods`), the compiled programs of a
design (`programs`, stored by `aot`), `calib.fit` and `calib.fit_many` (`fit`, `many`),
the `Fit` (`results`), the model checks (`checks`) and `calib.sbc`.
"""
