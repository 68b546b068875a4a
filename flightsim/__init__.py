"""uavscan flightsim package."""
