"""What a user opens: USD stages and preview images."""
