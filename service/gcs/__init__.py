"""`fathom gcs`: the operator command line (MAVSDK, plus the project pymavlink client)."""
