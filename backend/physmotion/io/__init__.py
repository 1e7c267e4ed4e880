"""Files in and out: the shared schemas, detections, keypoint importers, the result file and its exports."""
