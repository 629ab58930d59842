"""The model: the ProMP, the endpoint network, DKMP as one policy, and what it says of itself."""
