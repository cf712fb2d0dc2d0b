"""The localization and routing server: FastAPI master, localization workers, dashboard, replay client."""
