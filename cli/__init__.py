"""Thin typer command lines over lcps_prep and lcps_model (each app imports only its own stage)."""
