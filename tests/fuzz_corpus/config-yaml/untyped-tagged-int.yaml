a: !!int
