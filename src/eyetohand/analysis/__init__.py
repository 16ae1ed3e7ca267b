"""What is done with a calibration: verification and drift (:mod:`.verify`), point planning
(:mod:`.plan`), the report (:mod:`.report`), the paper's reproduction (:mod:`.paper`) and the
reference [19] baseline (:mod:`.baseline`)."""
