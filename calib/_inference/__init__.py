"""From observations to a posterior: priors, the inference options (`methods`), the
compiled programs of a kind of experiment (`programs`), `calib.fit` and `calib.fit_many`
(`fit`, `many`), the `Fit` (`results`), the model checks (`checks`), the importance
correction and `calib.sbc`.
"""
