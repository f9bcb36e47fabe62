"""The HTTP front door: a FastAPI app (`server.api.app.create_app`) with one router per concern."""
