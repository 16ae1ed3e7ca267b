"""Images: target detection (:mod:`.detect`) and pairing detections with the robot log
(:mod:`.pairing`)."""
