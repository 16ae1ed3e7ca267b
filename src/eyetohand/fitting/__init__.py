"""Fitting a model to pairs: the fit pipeline and its cache (:mod:`.pipeline`), the checks of the fit
path's arguments (:mod:`.checks`), cross-validation (:mod:`.crossval`), model choice (:mod:`.choice`),
the outlier search (:mod:`.outliers`), uncertainty (:mod:`.uncertainty`), what a calibration stores
about its fit (:mod:`.diagnostics`) and the tool offset from poses at several tool angles
(:mod:`.rotation`)."""
