"""One module per prior family; each public function returns a :class:`uwprior.PriorResult`."""
