"""Package transfer: hand the soft package from the left to the right arm and place it in the tray."""
