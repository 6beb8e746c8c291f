"""SkyFed learning package: policies and baselines. Never imports mjsim."""
