"""controllers: feedback laws (LQR, PPO), backup controllers and the Safety Supervisor."""

from controllers.base import Certified, Controller, Supervisor

__all__ = ["Certified", "Controller", "Supervisor"]
