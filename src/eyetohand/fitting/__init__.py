"""Fitting a model to pairs: the fit pipeline (:mod:`.pipeline`), model choice by cross-validation
(:mod:`.choice`), the outlier search (:mod:`.outliers`), uncertainty (:mod:`.uncertainty`) and the tool
offset from poses at several tool angles (:mod:`.rotation`)."""
