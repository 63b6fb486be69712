"""The keyboard GUI for recording demonstrations (Tk)."""
