"""OpenVLA-style discrete-action-token VLAs with a soft-prompt goal and exact log-probs."""
