# Lightning callbacks, each a dict entry so experiments can add or drop them by key.
{}
