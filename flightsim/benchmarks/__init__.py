"""flightsim benchmarks (`uavscan bench render|flight|link`)."""
