# Any installed generator by its entry-point name (see python -m fluidgan.plugins):
#   python -m fluidgan.simulate scene=plugin scene.name=my_scene +scene.some_param=3
name: ???
