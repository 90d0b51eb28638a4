"""The top floor: the comparison command lines, the experiment suite and its report, the mine."""
