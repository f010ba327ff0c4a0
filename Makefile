VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test install clean firmware docs-figures

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[rl,dev,video,ray]"
	$(PY) -m omni_env.engine.warm  # compile the engine once, so the first env starts at once
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	SDL_VIDEODRIVER=dummy $(VENV)/bin/omni-nav demo --out out

# the firmware first where its toolchain can be had (tests/test_firmware.py skips otherwise)
test: $(STAMP)
	@$(MAKE) --no-print-directory firmware \
	  || echo "make firmware failed: tests/test_firmware.py will skip"
	SDL_VIDEODRIVER=dummy MPLBACKEND=Agg $(PY) -m pytest

# rerun every job whose figures the docs quote and rewrite their blocks (a few minutes)
docs-figures: $(STAMP)
	SDL_VIDEODRIVER=dummy MPLBACKEND=Agg $(VENV)/bin/omni-nav docs-figures --write --all

clean:
	rm -rf $(VENV) out firmware/build


# --- firmware/: the ATmega8 firmware and its simavr harness (firmware/README.md) ---------------
FW_DEBS := gcc-avr avr-libc simavr libsimavr-dev
FW_BUILD := firmware/build
FW_CFLAGS := -mmcu=atmega8 -DF_CPU=7372800UL -Os -std=gnu11 -Wall -Wextra -Werror \
	-ffunction-sections -fdata-sections -Wl,--gc-sections -Wl,--undefined=_mmcu,--section-start=.mmcu=0x910000 \
	-idirafter /usr/include/simavr
FW_SRC := firmware/main.c firmware/link.c
FW_HDR := firmware/config.h firmware/link.h
HARNESS_SRC := firmware/harness/harness.c

# the toolchain, installed only where a package is missing (apt lists updated first)
$(FW_BUILD)/.toolchain:
	@missing=""; for p in $(FW_DEBS); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" \
	    || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  sudo=""; [ "$$(id -u)" = 0 ] || sudo="sudo -n"; \
	  echo "firmware: installing$$missing"; \
	  { $$sudo apt-get update -qq && $$sudo env DEBIAN_FRONTEND=noninteractive \
	    apt-get install -y -qq $$missing; } \
	  || { echo "firmware: could not install$$missing (run: sudo apt-get install$$missing)"; \
	       exit 1; }; \
	fi
	@mkdir -p $(FW_BUILD) && touch $@

$(FW_BUILD)/omni.elf: $(FW_SRC) $(FW_HDR) | $(FW_BUILD)/.toolchain
	avr-gcc $(FW_CFLAGS) -o $@ $(FW_SRC)

$(FW_BUILD)/omni-harness: $(HARNESS_SRC) | $(FW_BUILD)/.toolchain
	cc -O2 -std=gnu11 -Wall -Wextra -Werror -I/usr/include/simavr -o $@ $(HARNESS_SRC) \
	  -lsimavr -lm

# the image to flash (avrdude -p m8 -U flash:w:firmware/build/omni.hex:i), without simavr's section
$(FW_BUILD)/omni.hex: $(FW_BUILD)/omni.elf
	avr-objcopy -O ihex -R .mmcu -R .eeprom $< $@

firmware: $(FW_BUILD)/omni.elf $(FW_BUILD)/omni.hex $(FW_BUILD)/omni-harness
	@avr-size -C --mcu=atmega8 $(FW_BUILD)/omni.elf | grep -E "Device|Program|Data"
