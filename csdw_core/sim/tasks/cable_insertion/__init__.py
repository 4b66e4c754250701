"""Cable insertion: hand the plug from the left to the right arm and insert it until it latches."""
