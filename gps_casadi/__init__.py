"""gps-casadi: trajectory optimization by sequential convex programming that learns its own
initial guesses (guided policy search; Kim, Elango, Malyuta, Açıkmeşe)."""

__version__ = "0.1.0"
