import gcode_dem as gd


def test_block_contact_count_formula():
    layers, rows, columns = 3, 4, 5
    model = gd.build_model(gd.rectangle(layers, rows, columns))
    expected = layers * (rows - 1) * columns + layers * rows * (columns - 1) + (layers - 1) * rows * columns
    assert len(model.contacts) == expected
    assert model.contacts.plate.sum() == rows * columns
