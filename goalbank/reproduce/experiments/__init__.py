"""One module per experiment of the paper (see goalbank.reproduce.registry for the order)."""
