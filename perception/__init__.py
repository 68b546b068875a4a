"""uavscan perception package."""
