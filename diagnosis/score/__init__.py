"""Scoring detections: against ground truth, under the protocol (random and the best no-localizer baseline), season-pair experiments."""
